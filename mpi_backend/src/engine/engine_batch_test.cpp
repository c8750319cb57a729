// engine_batch_test.cpp: frame-parallel batches (Engine::renders_alone, handle_alone) on loopback
// ranks: which requests may go alone, and that every rank's frame of a batch is the frame all
// ranks render together, bit for bit.
#include "engine/engine.h"

#include <gtest/gtest.h>

#include <mutex>

#include "comm/loopback_comm.h"
#include "test_paths.h"

namespace sw {
namespace {

using nlohmann::json;

json render(double azimuth, const std::string& format = "raw") {
  return {{"v", 1},           {"type", "render"}, {"id", azimuth}, {"dataset", "cthead"},
          {"view", {{"azimuth", azimuth}, {"elevation", 15}}},    {"width", 96},
          {"height", 80},     {"transfer_function", "ct-bone"},    {"format", format}};
}

EngineSettings cthead_settings(Residency residency = Residency::replicated) {
  EngineSettings s;
  s.catalog.dirs = {test::source_dir() + "/data"};
  s.residency = residency;
  return s;
}

TEST(EngineBatch, EveryRankRendersItsRequestAsThePoolWould) {
  // Views on all three principal axes, more requests than ranks at P = 2.
  const std::vector<json> views = {render(10), render(80, "png"), render(135), render(200)};
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    std::vector<Reply> together(views.size());  // rank 0's replies, the pool serving one at a time
    std::vector<Reply> alone(views.size());     // the same requests as batches, each from the rank that made it
    std::vector<int> accepted(views.size(), -1);
    std::mutex mu;
    run_loopback(P, [&](Communicator& comm) {
      Engine engine(comm, cthead_settings());
      for (size_t n = 0; n < views.size(); ++n) {
        Reply r = engine.handle(parse_request(views[n], P));
        if (comm.rank() == 0) together[n] = std::move(r);
      }
      for (size_t first = 0; first < views.size(); first += P) {
        std::vector<Request> batch;
        for (size_t n = first; n < std::min(views.size(), first + P); ++n) batch.push_back(parse_request(views[n], P));
        if (comm.rank() == 0)
          for (size_t q = 0; q < batch.size(); ++q) accepted[first + q] = engine.renders_alone(batch[q]);
        Reply r = engine.handle_alone(batch);
        std::lock_guard<std::mutex> lock(mu);
        if (comm.rank() < static_cast<int>(batch.size())) alone[first + comm.rank()] = std::move(r);
        else EXPECT_TRUE(r.header.is_null()) << "a rank past the batch rendered something";
      }
      // After the batches the ranks still agree on their shared state (buffer admissions,
      // LRU clock): a larger collective frame, which every rank admits together, runs.
      json larger = render(300);
      larger["width"] = 160;
      Reply after = engine.handle(parse_request(larger, P));
      if (comm.rank() == 0) { EXPECT_EQ(after.header["ok"], true) << after.header.dump(); }
    });
    for (size_t n = 0; n < views.size(); ++n) {
      SCOPED_TRACE("request " + std::to_string(n));
      EXPECT_EQ(accepted[n], 1);
      ASSERT_EQ(together[n].header["ok"], true) << together[n].header.dump();
      ASSERT_EQ(alone[n].header["ok"], true) << alone[n].header.dump();
      EXPECT_FALSE(together[n].header.contains("batch"));
      EXPECT_EQ(alone[n].header["batch"]["slot"], int(n % P));
      EXPECT_EQ(alone[n].header["ranks"].size(), 1u);  // one rank rendered it
      EXPECT_EQ(alone[n].header["partition"]["method"], together[n].header["partition"]["method"]);
      ASSERT_FALSE(alone[n].payload.empty());
      EXPECT_TRUE(alone[n].payload == together[n].payload) << "the batched frame differs from the pool's";
    }
  }
}

TEST(EngineBatch, OnlyReadyDefaultRendersGoAlone) {
  run_loopback(2, [&](Communicator& comm) {
    Engine engine(comm, cthead_settings());
    const Request first = parse_request(render(10), 2);
    if (comm.rank() == 0) { EXPECT_FALSE(engine.renders_alone(first)) << "not resident yet"; }
    engine.handle(first);  // loads, classifies, encodes the axis of its view only
    if (comm.rank() == 0) {
      EXPECT_TRUE(engine.renders_alone(parse_request(render(20), 2))) << "the same principal axis";
      EXPECT_FALSE(engine.renders_alone(parse_request(render(100), 2))) << "an axis not encoded yet";
    }
    for (int n = 0; n < 64; ++n) engine.handle(first);  // each encodes a part (about 1/16) of another axis
    if (comm.rank() != 0) return;
    EXPECT_TRUE(engine.renders_alone(parse_request(render(100), 2)));
    EXPECT_TRUE(engine.renders_alone(parse_request(render(250), 2)));
    json other_tf = render(10);
    other_tf["transfer_function"] = "ct-skin";  // a new classification is collective work
    EXPECT_FALSE(engine.renders_alone(parse_request(other_tf, 2)));
    json mip = render(10);
    mip["blend"] = "mip";  // another blend mode keeps other voxels in its encodings
    EXPECT_FALSE(engine.renders_alone(parse_request(mip, 2)));
    for (auto [key, value] : {std::pair<const char*, json>{"method", "1d"}, {"compositing", "binary_swap"}}) {
      json asked = render(10);
      asked[key] = value;  // an asked-for parallel layout is served by all ranks
      EXPECT_FALSE(engine.renders_alone(parse_request(asked, 2))) << key;
    }
    json status = {{"v", 1}, {"type", "status"}};
    EXPECT_FALSE(engine.renders_alone(parse_request(status, 2)));
  });
}

TEST(EngineBatch, DistributedResidencyNeverGoesAlone) {
  run_loopback(2, [&](Communicator& comm) {
    Engine engine(comm, cthead_settings(Residency::distributed));
    const Request r = parse_request(render(10), 2);
    engine.handle(r);
    if (comm.rank() == 0) { EXPECT_FALSE(engine.renders_alone(r)) << "a rank holds only its slab and module"; }
  });
}

TEST(EngineBatch, OneRankPoolNeverBatches) {
  run_loopback(1, [&](Communicator& comm) {
    Engine engine(comm, cthead_settings());
    const Request r = parse_request(render(10), 1);
    engine.handle(r);
    EXPECT_FALSE(engine.renders_alone(r));
  });
}

}  // namespace
}  // namespace sw
