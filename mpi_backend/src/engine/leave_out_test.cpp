// leave_out_test.cpp: the engine's skips leave the image unchanged (results/leave_out.md), on loopback ranks:
// no repartition while the stored modules cover the view (EngineSettings::leave_out), no `over` stage for a
// merge partition, and ranks whose module composites nothing send nothing.
#include "engine/engine.h"

#include <gtest/gtest.h>

#include <functional>
#include <memory>
#include <vector>

#include "comm/loopback_comm.h"
#include "test_paths.h"

namespace sw {
namespace {

using nlohmann::json;

// Nucleon (41^3, shared data): a visible core, transparent outside.
json request(double azimuth, double elevation, const std::string& method, const std::string& compositing) {
  return {{"v", 1}, {"type", "render"}, {"dataset", "nucleon"}, {"width", 64}, {"height", 64},
          {"transfer_function", {{"opacity", {{0, 0}, {0.55, 0}, {0.7, 0.8}, {1, 1}}}}}, {"format", "raw"},
          {"method", method}, {"compositing", compositing},
          {"view", {{"azimuth", azimuth}, {"elevation", elevation}}}};
}

EngineSettings settings(Residency residency, bool unchanged_modules = true) {
  EngineSettings s;
  s.catalog.dirs = {test::shared_data()};
  s.residency = residency;
  s.leave_out.unchanged_modules = unchanged_modules;
  return s;
}

// Runs `requests` on P loopback ranks against one engine per settings entry, request n on engine
// which[n]; returns rank 0's replies.
std::vector<Reply> run(int P, const std::vector<EngineSettings>& engines, const std::vector<json>& requests,
                       const std::vector<int>& which) {
  std::vector<Reply> out(requests.size());
  run_loopback(P, [&](Communicator& comm) {
    std::vector<std::unique_ptr<Engine>> e;
    for (const EngineSettings& s : engines) e.push_back(std::make_unique<Engine>(comm, s));
    for (size_t n = 0; n < requests.size(); ++n) {
      Reply r = e[which[n]]->handle(parse_request(requests[n], P));
      if (comm.rank() == 0) out[n] = std::move(r);
    }
  });
  for (const Reply& r : out) EXPECT_TRUE(r.header.value("ok", false)) << r.header.dump();
  return out;
}

TEST(EngineLeaveOut, NoRepartitionWhileTheStoresCoverTheView) {
  // Engine 0 skips the exchange when nothing changed; engine 1 sends every module again each frame.
  std::vector<json> reqs;
  std::vector<int> which;
  for (int n = 0; n < 4; ++n)
    for (int e : {0, 1}) reqs.push_back(request(20 + 0.5 * n, 10, "1d", "automatic")), which.push_back(e);
  const std::vector<Reply> r =
      run(3, {settings(Residency::distributed), settings(Residency::distributed, false)}, reqs, which);
  for (size_t n = 0; n < r.size(); n += 2) {
    EXPECT_EQ(r[n].payload, r[n + 1].payload) << "frame " << n / 2;  // bit for bit
    EXPECT_FALSE(r[n].payload.empty());
    EXPECT_TRUE(r[n + 1].header["repartitioned"].get<bool>());
    EXPECT_GT(r[n + 1].header["bytes_moved"].get<int64_t>(), 0);
    if (n > 0) {  // after the first frame the small steps stay inside the stored lines
      EXPECT_FALSE(r[n].header["repartitioned"].get<bool>()) << "frame " << n / 2;
      EXPECT_EQ(r[n].header["bytes_moved"].get<int64_t>(), 0);
    }
  }
}

TEST(EngineLeaveOut, AMergePartitionNeedsNoOverStage) {
  // merge_gatherv (merge only) and column_over_merge (over down each column, then merge) agree bit for bit.
  std::vector<json> reqs;
  std::vector<int> which;
  for (double az : {15.0, 80.0})
    for (const char* c : {"merge_gatherv", "column_over_merge"})
      reqs.push_back(request(az, 12, "1d-balanced", c)), which.push_back(0);
  const std::vector<Reply> r = run(3, {settings(Residency::replicated)}, reqs, which);
  for (size_t n = 0; n < r.size(); n += 2) {
    EXPECT_EQ(r[n].payload, r[n + 1].payload) << "view " << n / 2;
    EXPECT_FALSE(r[n].payload.empty());
  }
}

TEST(EngineLeaveOut, RanksWithNothingToCompositeSendNothing) {
  // Volume blocks at P = 8 on nucleon's small visible core: the outer blocks composite nothing.
  const std::vector<Reply> r = run(8, {settings(Residency::replicated)}, {request(10, 5, "volume", "over_gather")}, {0});
  int empty = 0;
  for (const json& rank : r[0].header["ranks"]) {
    if (rank["voxels_composited"].get<int64_t>() > 0) continue;
    ++empty;
    EXPECT_EQ(rank["bytes_sent"].get<int64_t>(), 0) << "rank " << rank["rank"];
  }
  EXPECT_GT(empty, 0);
  EXPECT_LT(empty, 8);
}

}  // namespace
}  // namespace sw
