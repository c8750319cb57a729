// engine_switch_test.cpp: what a frame that turns to another principal axis does (issue 8's
// "no hitch"), on loopback ranks with the bundled CThead, replicated.
#include "engine/engine.h"

#include <gtest/gtest.h>

#include <mutex>
#include <set>

#include "comm/loopback_comm.h"
#include "partition/column_cost.h"
#include "test_paths.h"

namespace sw {
namespace {

using nlohmann::json;

json render(double azimuth, double elevation = 15, int slice_samples = 1) {
  return {{"v", 1},           {"type", "render"}, {"id", azimuth}, {"dataset", "cthead"},
          {"view", {{"azimuth", azimuth}, {"elevation", elevation}}},    {"width", 96},
          {"height", 80},     {"transfer_function", "ct-bone"},
          {"quality", {{"ert", 0.95}, {"slice_samples", slice_samples}}}, {"format", "raw"}};
}

EngineSettings cthead_settings() {
  EngineSettings s;
  s.catalog.dirs = {test::source_dir() + "/data"};
  s.residency = Residency::replicated;
  return s;
}

// Rank 0's replies to the views, in order, on P fresh loopback ranks.
std::vector<Reply> run(int P, const std::vector<double>& azimuths) {
  std::vector<Reply> out(azimuths.size());
  run_loopback(P, [&](Communicator& comm) {
    Engine engine(comm, cthead_settings());
    for (size_t n = 0; n < azimuths.size(); ++n) {
      Reply r = engine.handle(parse_request(render(azimuths[n]), P));
      if (comm.rank() == 0) out[n] = std::move(r);
    }
  });
  return out;
}

std::vector<int64_t> module_voxels(const Reply& r) {
  std::vector<int64_t> v;
  for (const json& rank : r.header["ranks"]) v.push_back(rank["voxels"].get<int64_t>());
  return v;
}

// The 1d-balanced strip shares follow the ranks' measured times per principal axis: the first frame
// on x is cut as a fresh pool cuts its first frame on x (equal shares), whatever the shares z's frames
// moved to (a strip's time per voxel follows the view: z's shares on x left one rank waiting 2 ms).
TEST(EngineSwitch, AnAxisFirstFrameIsCutWithEqualSharesWhateverAnotherAxisLearned) {
  const std::vector<double> along_z = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9};
  const double x_view = 40;
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    std::vector<double> orbit = along_z;
    orbit.push_back(x_view);
    const std::vector<Reply> a = run(P, orbit);
    for (const Reply& r : a) ASSERT_EQ(r.header["ok"], true) << r.header.dump();
    const Reply& last_z = a[along_z.size() - 1];
    const Reply& turn = a.back();
    ASSERT_EQ(last_z.header["partition"]["principal_axis"], "z");
    ASSERT_EQ(last_z.header["partition"]["method"], "1d-balanced");
    ASSERT_EQ(turn.header["partition"]["principal_axis"], "x");
    // z's shares moved: its last frame is not cut as a fresh pool's first frame of that view.
    const std::vector<Reply> fresh_z = run(P, {along_z.back()});
    ASSERT_NE(module_voxels(last_z), module_voxels(fresh_z[0])) << "the shares never left equal: nothing checked";
    const std::vector<Reply> fresh_x = run(P, {x_view});
    EXPECT_EQ(module_voxels(turn), module_voxels(fresh_x[0]));
    EXPECT_TRUE(turn.payload == fresh_x[0].payload);  // any cuts, the same pixels
  }
}

// A turn to an axis whose encoding was made a part at a time cuts on a table built with its last
// part, and a turn back finds its axis's table by the projections' id: neither frame's plan builds
// a cut table or compares the counts whole (cthead 256's first switch to x: the table's build was
// most of a 1.3 ms plan). Another data set's cuts on its three axes in between (more tables than
// the cache keeps) do not change that: the data set holds its tables.
TEST(EngineSwitch, ATurnToAWholeAxisAndBackBuildsNoCutTable) {
  std::vector<json> orbit;
  for (int n = 0; n < 40; ++n) orbit.push_back(render(0.5 * n));  // along z: x and y encoded a part a frame
  const size_t other = orbit.size();
  for (std::array<double, 2> v : {std::array<double, 2>{0, 15}, {90, 0}, {0, 85}})
    orbit.push_back(render(v[0], v[1], 2));  // the other data set (cthead@slice_samples=2) on z, x, y
  const size_t turn = orbit.size(), back = turn + 1;
  orbit.push_back(render(40));    // x
  orbit.push_back(render(19.5));  // z again
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    std::vector<Reply> replies(orbit.size());
    std::vector<std::vector<ColumnCostCacheStats>> during(orbit.size(), std::vector<ColumnCostCacheStats>(P));
    std::mutex mu;
    run_loopback(P, [&](Communicator& comm) {
      Engine engine(comm, cthead_settings());
      for (size_t n = 0; n < orbit.size(); ++n) {
        const ColumnCostCacheStats before = column_cost_cache_stats();  // this rank's thread
        Reply r = engine.handle(parse_request(orbit[n], P));
        const ColumnCostCacheStats after = column_cost_cache_stats();
        std::lock_guard<std::mutex> lock(mu);
        during[n][comm.rank()] = {after.built - before.built, after.compared - before.compared};
        if (comm.rank() == 0) replies[n] = std::move(r);
      }
    });
    for (const Reply& r : replies) ASSERT_EQ(r.header["ok"], true) << r.header.dump();
    ASSERT_EQ(replies[other - 1].header["ranks"][0]["axes_ready"], "xyz") << "every axis whole before the turn";
    for (size_t n = other; n < turn; ++n) {
      ASSERT_EQ(replies[n].header["partition"]["method"], "1d-balanced");
      ASSERT_EQ(replies[n].header["partition"]["principal_axis"], std::string(1, "zxy"[n - other]));
      for (int q = 0; q < P; ++q) ASSERT_GE(during[n][q].built, 1u) << "the other data set's table, axis " << n - other;
    }
    ASSERT_EQ(replies[turn].header["partition"]["principal_axis"], "x");
    ASSERT_EQ(replies[back].header["partition"]["principal_axis"], "z");
    ASSERT_EQ(replies[turn].header["partition"]["method"], "1d-balanced");
    for (int q = 0; q < P; ++q) {
      SCOPED_TRACE("rank " + std::to_string(q));
      EXPECT_GE(during[0][q].built, 1u) << "the first frame cuts on a table it builds: the counter counts";
      EXPECT_EQ(during[turn][q].built, 0u) << "the turn to x built a cut table";
      EXPECT_EQ(during[turn][q].compared, 0u);
      EXPECT_EQ(during[back][q].built, 0u) << "the turn back to z built a cut table";
      EXPECT_EQ(during[back][q].compared, 0u) << "the turn back to z compared the counts whole";
    }
  }
}

// Every rank's partial image is sized by the first frame of a data set for any view: the frames after
// it, axis switches included, do not grow it (a buffer that grows on a switch frame is allocated anew
// and page-faulted in on that frame: the partial image at cthead 256's first switch to x).
TEST(EngineSwitch, NoBufferGrowsAfterTheFirstFrame) {
  std::vector<json> orbit;
  const json status = {{"v", 1}, {"type", "status"}};
  orbit.push_back(render(0));
  orbit.push_back(status);
  for (int az = 1; az < 90; ++az) orbit.push_back(render(az));                    // z, then x
  for (int el = 20; el <= 85; el += 5) orbit.push_back(render(89, el));           // to y
  for (int az = 89; az >= 0; az -= 4) orbit.push_back(render(az, -15));          // x, z below
  orbit.push_back(status);
  for (int P : {1, 2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    std::vector<Reply> replies(orbit.size());
    run_loopback(P, [&](Communicator& comm) {
      Engine engine(comm, cthead_settings());
      for (size_t n = 0; n < orbit.size(); ++n) {
        Reply r = engine.handle(parse_request(orbit[n], P));
        if (comm.rank() == 0) replies[n] = std::move(r);
      }
    });
    std::set<std::string> axes;
    for (size_t n = 0; n + 1 < orbit.size(); ++n) {
      ASSERT_EQ(replies[n].header["ok"], true) << replies[n].header.dump();
      if (n != 1) axes.insert(replies[n].header["partition"]["principal_axis"].get<std::string>());
    }
    EXPECT_EQ(axes.size(), 3u) << "the orbit crosses every principal axis";
    const int64_t first = replies[1].header["datasets"][0]["buffer_bytes"].get<int64_t>();
    const int64_t last = replies.back().header["datasets"][0]["buffer_bytes"].get<int64_t>();
    EXPECT_GT(first, 0);
    // The partial image (hundreds of KiB a switch before) grows no more; the compositors' own send and
    // receive vectors may still grow by a few KiB as the strips' pixel counts change (3.6 KiB here).
    EXPECT_GE(last, first);
    EXPECT_LT(last - first, 64 * 1024) << "buffers grew after the first frame (largest rank's bytes)";
  }
}

}  // namespace
}  // namespace sw
