// error_estimate_test.cpp: pending before the calibration is ready, then a finite estimate; quality.max_rmse
// picks a setting whose measured error is within the bound; the cache's bound; the bounded volume copy.
#include "engine/error_estimate.h"

#include <filesystem>
#include <fstream>

#include <unistd.h>

#include <gtest/gtest.h>

#include "io/volume_io.h"
#include "phantoms.h"
#include "reference/image_error.h"
#include "reference/reference_raycast.h"

namespace sw {
namespace {

using namespace std::chrono_literals;
using nlohmann::json;
namespace fs = std::filesystem;

constexpr auto kPatience = 20s;  // a calibration of the phantom takes well under a second

TransferFunction surface_tf(double threshold) {
  TransferFunction tf = test::ramp_tf(true, false);
  tf.opacity = {{threshold, 0.0}, {threshold + 30, 0.9}, {255, 0.9}};
  return tf;
}

std::shared_ptr<const Volume> phantom() {
  return std::make_shared<const Volume>(test::make_blobs(36, 32, 28, {1, 1, 2}));
}

EstimatorOptions small_options() {
  EstimatorOptions o;
  o.calibration.size = 32;
  o.idle_priority = false;  // a loaded test host would starve it
  return o;
}

json render_header(double threshold, json quality = json::object()) {
  return {{"v", 1}, {"type", "render"}, {"dataset", "blobs"}, {"view", {{"azimuth", 15}, {"elevation", 20}}},
          {"width", 64}, {"height", 64}, {"transfer_function", transfer_function_to_json(surface_tf(threshold))},
          {"quality", quality}};
}

json ok_render_reply() { return ok_reply(nullptr, RequestType::render); }

TEST(ErrorEstimator, PendingUntilTheCalibrationIsReadyThenAFiniteEstimate) {
  std::mutex gate;
  gate.lock();  // the volume source waits for the test: the first frames see no calibration
  std::atomic<int> loads{0};
  ErrorEstimator est([&](const std::string&) {
    std::lock_guard<std::mutex> open(gate);
    ++loads;
    return phantom();
  }, small_options());
  Request r = parse_request(render_header(70, {{"max_rmse", 3.0}}).dump(), 1);
  std::string header = render_header(70, {{"max_rmse", 3.0}}).dump();
  const std::string before = header;
  const json note = est.resolve(r, header);
  EXPECT_EQ(note, "pending");
  EXPECT_EQ(header, before) << "before calibration the request keeps its own (exact) settings";
  EXPECT_EQ(r.ert, 1.0f);
  json h = ok_render_reply();
  est.annotate(r, note, h);
  EXPECT_EQ(h["estimate"], "pending");
  EXPECT_TRUE(h["estimated_rmse"].is_null());
  EXPECT_EQ(h["quality_choice"], "pending");
  EXPECT_EQ(h["quality_used"], (json{{"ert", 1.0}, {"min_opacity", 0.0}, {"slice_samples", 1}, {"mode", "still"}}));
  for (int n = 0; n < 3; ++n) est.annotate(r, nullptr, h);  // frames while it runs queue nothing more
  gate.unlock();
  ASSERT_TRUE(est.wait_idle(kPatience));
  EXPECT_EQ(loads.load(), 1);
  EXPECT_EQ(est.calibrations_run(), 1u);
  json later = ok_render_reply();
  est.annotate(r, nullptr, later);
  EXPECT_EQ(later["estimate"], "ready");
  ASSERT_TRUE(later["estimated_rmse"].is_number());
  EXPECT_TRUE(std::isfinite(later["estimated_rmse"].get<double>()));
  EXPECT_GT(later["estimated_rmse"].get<double>(), 0);
  EXPECT_FALSE(later.contains("quality_choice"));
  // An error reply gets nothing; a setting between candidates gets the nearest one's estimate.
  json refused = error_reply(nullptr, ProtocolError("invalid_request", "width", "no"));
  est.annotate(r, nullptr, refused);
  EXPECT_FALSE(refused.contains("estimate"));
  Request between = r;
  between.ert = 0.97f;
  json h2 = ok_render_reply();
  est.annotate(between, nullptr, h2);
  EXPECT_EQ(h2["estimate"], "nearest");
}

TEST(ErrorEstimator, MaxRmsePicksASettingWhoseMeasuredErrorIsWithinTheBound) {
  const auto vol = phantom();
  ErrorEstimator est([&](const std::string&) { return vol; }, small_options());
  Request probe = parse_request(render_header(70).dump(), 1);
  json h = ok_render_reply();
  est.annotate(probe, nullptr, h);
  ASSERT_TRUE(est.wait_idle(kPatience));
  const std::optional<Calibration> cal = est.calibration_of(probe);
  ASSERT_TRUE(cal);
  // Held-out view at full size and full reference quality.
  auto measured = [&](const Request& r) {
    Renderer renderer(vol);
    renderer.set_transfer_function(r.tf);
    RenderOptions ro;
    setting_of(r).apply(ro);
    return image_error(renderer.render(r.view, ro), reference_raycast(*vol, r.tf, r.view, ReferenceOptions{0.25, 1, {}}))
        .rmse();
  };
  const double exact = measured(probe);
  ASSERT_GT(exact, 0.5);
  // A bound twice the exact error: the estimate is within a factor 2 (calibration_test), so what it picks stays under.
  const double bound = 2 * exact;
  std::string header = render_header(70, {{"max_rmse", bound}}).dump();
  Request r = parse_request(header, 1);
  const json note = est.resolve(r, header);
  EXPECT_EQ(note, "met");
  const Request as_sent = parse_request(header, 2);  // what the other ranks render
  EXPECT_EQ(setting_of(as_sent), setting_of(r));
  EXPECT_LE(measured(r), bound) << "picked " << setting_of(r).to_json();
  // The pick is the cheapest candidate whose estimate meets the bound: no cheaper one does.
  const SettingCalibration* picked = cal->nearest(setting_of(r));
  const FrameEstimate at_pick = est.estimate(r);
  ASSERT_TRUE(at_pick.rmse);
  EXPECT_LE(*at_pick.rmse, bound);
  for (const SettingCalibration& c : cal->settings)
    if (c.cpu_ms < picked->cpu_ms) {
      EXPECT_GT(expected_rmse(c, at_pick.coverage), bound) << c.setting.to_json();
    }
  // Twice the exact error is met by the fastest candidate itself (nothing is cheaper), so a second
  // bound halfway between the lowest estimate and the fastest candidate's: the fastest misses it, and
  // the pick must be slower, with every cheaper candidate over the bound.
  const SettingCalibration* fastest = &cal->settings.front();
  double lowest = expected_rmse(*fastest, at_pick.coverage);
  for (const SettingCalibration& c : cal->settings) {
    if (c.cpu_ms < fastest->cpu_ms) fastest = &c;
    lowest = std::min(lowest, expected_rmse(c, at_pick.coverage));
  }
  ASSERT_LT(lowest, expected_rmse(*fastest, at_pick.coverage)) << "the fastest setting is the most accurate";
  const double tight = (lowest + expected_rmse(*fastest, at_pick.coverage)) / 2;
  std::string tight_header = render_header(70, {{"max_rmse", tight}}).dump();
  Request t = parse_request(tight_header, 1);
  EXPECT_EQ(est.resolve(t, tight_header), "met");
  const SettingCalibration* tight_pick = cal->nearest(setting_of(t));
  ASSERT_TRUE(tight_pick);
  EXPECT_LE(expected_rmse(*tight_pick, at_pick.coverage), tight) << setting_of(t).to_json();
  int cheaper = 0;  // candidates cheaper than the tight pick: each must miss the bound
  for (const SettingCalibration& c : cal->settings)
    if (c.cpu_ms < tight_pick->cpu_ms) {
      ++cheaper;
      EXPECT_GT(expected_rmse(c, at_pick.coverage), tight) << c.setting.to_json();
    }
  EXPECT_GT(cheaper, 0) << "the fastest candidate misses the tight bound, so something cheaper than the pick exists";
  std::printf("tight bound %.3f: pick %s, %d cheaper candidates over it\n", tight, setting_of(t).to_json().dump().c_str(),
              cheaper);
  json reply = ok_render_reply();
  est.annotate(r, note, reply);
  EXPECT_EQ(reply["quality_choice"], "met");
  const json chosen = setting_of(r).to_json();
  for (const auto& [knob, value] : chosen.items()) EXPECT_EQ(reply["quality_used"][knob], value);
  // A bound no setting meets: the most accurate setting, and the flag.
  std::string strict = render_header(70, {{"max_rmse", 1e-4}}).dump();
  Request s = parse_request(strict, 1);
  EXPECT_EQ(est.resolve(s, strict), "unmet");
  const FrameEstimate best = est.estimate(s);
  for (const SettingCalibration& c : cal->settings) EXPECT_GE(expected_rmse(c, best.coverage) + 1e-12, *best.rmse);
}

TEST(ErrorEstimator, KeepsAtMostItsBoundAndForgetsUnloadedDataSets) {
  EstimatorOptions o = small_options();
  o.max_entries = 2;
  o.calibration.size = 16;
  o.calibration.views = {{30, 20}};
  ErrorEstimator est([](const std::string&) { return std::make_shared<const Volume>(test::make_blobs(16, 16, 16)); }, o);
  std::vector<Request> rs;
  for (double t : {60, 80, 100}) {
    rs.push_back(parse_request(render_header(t).dump(), 1));
    json h = ok_render_reply();
    est.annotate(rs.back(), nullptr, h);
    ASSERT_TRUE(est.wait_idle(kPatience));
    EXPECT_LE(est.entries(), 2u);
  }
  EXPECT_EQ(est.entries(), 2u);
  EXPECT_EQ(est.estimate(rs[0]).status, EstimateStatus::pending) << "the least recently used one was dropped";
  EXPECT_EQ(est.estimate(rs[2]).status, EstimateStatus::ready);
  Request unload = parse_request(json{{"v", 1}, {"type", "unload"}, {"dataset", "blobs"}}.dump(), 1);
  json h = ok_reply(nullptr, RequestType::unload);
  est.annotate(unload, nullptr, h);
  EXPECT_EQ(est.entries(), 0u);
  // A blend mode the reference does not render is unsupported, and never calibrated.
  json mip = render_header(60);
  mip["blend"] = "mip";
  Request m = parse_request(mip.dump(), 1);
  json hm = ok_render_reply();
  est.annotate(m, nullptr, hm);
  EXPECT_EQ(hm["estimate"], "unsupported");
  EXPECT_EQ(est.pending(), 0u);
}

TEST(ErrorEstimator, PendingQueueKeepsTheNewest) {
  std::mutex gate;
  gate.lock();
  EstimatorOptions o = small_options();
  o.max_pending = 2;
  o.calibration.size = 16;
  o.calibration.views = {{30, 20}};
  ErrorEstimator est([&](const std::string&) {
    std::lock_guard<std::mutex> open(gate);
    return std::make_shared<const Volume>(test::make_blobs(16, 16, 16));
  }, o);
  for (double t : {50, 60, 70, 80, 90}) {  // the first runs (held at the gate), four wait: two are kept
    Request r = parse_request(render_header(t).dump(), 1);
    json h = ok_render_reply();
    est.annotate(r, nullptr, h);
    if (t == 50) while (est.pending() != 0) std::this_thread::sleep_for(1ms);  // the worker took it
  }
  EXPECT_EQ(est.pending(), 2u);
  gate.unlock();
  ASSERT_TRUE(est.wait_idle(kPatience));
  EXPECT_EQ(est.calibrations_run(), 3u);
  EXPECT_EQ(est.estimate(parse_request(render_header(90).dump(), 1)).status, EstimateStatus::ready);
  EXPECT_EQ(est.estimate(parse_request(render_header(60).dump(), 1)).status, EstimateStatus::pending);
}

TEST(ErrorEstimator, BoundedCopyIsTheFileOrEveryKthVoxel) {
  fs::path dir = fs::temp_directory_path() / ("sw-estimate-test-" + std::to_string(::getpid()));
  fs::create_directories(dir);
  Volume v = test::make_blobs(10, 9, 7, {1, 2, 3});
  std::vector<uint8_t> bytes(v.data.begin(), v.data.end());
  std::ofstream(dir / "b.u8.raw", std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  std::ofstream(dir / "b.json") << json{{"file", "b.u8.raw"}, {"dims", v.dims}, {"dtype", "uint8"},
                                        {"endianness", "little"}, {"spacing", {1, 2, 3}}}.dump();
  const std::string path = (dir / "b.json").string();
  const Volume whole = load_volume(path);
  const Volume full = bounded_volume_copy(path, dir.string(), 10 * 9 * 7);
  EXPECT_EQ(full.dims, whole.dims);
  EXPECT_EQ(full.data, whole.data);
  EXPECT_EQ(full.value_range, whole.value_range);
  const Volume sub = bounded_volume_copy(path, dir.string(), 100);  // stride 2: 5 x 5 x 4 = 100
  EXPECT_EQ(sub.dims, (std::array<int, 3>{5, 5, 4}));
  EXPECT_DOUBLE_EQ(sub.spacing.z, 6);
  for (int z = 0; z < 4; ++z)
    for (int y = 0; y < 5; ++y)
      for (int x = 0; x < 5; ++x) ASSERT_EQ(sub.at(x, y, z), whole.at(2 * x, 2 * y, 2 * z));
  EXPECT_EQ(sub.value_range, whole.value_range) << "the whole file's range, as the engine classifies with";
  fs::remove_all(dir);
}

}  // namespace
}  // namespace sw
