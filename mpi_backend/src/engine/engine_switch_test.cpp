// engine_switch_test.cpp: what a frame that turns to another principal axis does (issue 8's
// "no hitch"), on loopback ranks with the bundled CThead, replicated.
#include "engine/engine.h"

#include <gtest/gtest.h>

#include "comm/loopback_comm.h"
#include "test_paths.h"

namespace sw {
namespace {

using nlohmann::json;

json render(double azimuth) {
  return {{"v", 1},           {"type", "render"}, {"id", azimuth}, {"dataset", "cthead"},
          {"view", {{"azimuth", azimuth}, {"elevation", 15}}},    {"width", 96},
          {"height", 80},     {"transfer_function", "ct-bone"},    {"quality", {{"ert", 0.95}}},
          {"format", "raw"}};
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

}  // namespace
}  // namespace sw
