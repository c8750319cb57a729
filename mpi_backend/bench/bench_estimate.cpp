// bench_estimate.cpp: how good the pool's per-frame error estimate is (engine/error_estimate.h, docs/estimate.md).
//
// Per data set (its preset, as bench_error_vs_time): the calibration the pool runs (its default
// options: 4 views at 96x96, reference step 0.5, on one thread), timed; then, on held-out views
// (bench_error_vs_time's six at 256x256 zoom 1, and two more at 384x256 zoom 1.5), every candidate
// setting rendered at full size against the full-quality reference (step 0.25): the estimate
// against the measured RMSE per view and pooled, and the worst ratio. Then quality.max_rmse: for
// bounds around the exact setting's estimate, the setting the pool would pick, and its measured
// error on the held-out views. Writes results/estimate.json; scripts/estimate_report.py makes the table.
#include <CLI/CLI.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>

#include <nlohmann/json.hpp>

#include "bench_paths.h"
#include "engine/calibration.h"
#include "io/volume_io.h"
#include "reference/image_error.h"
#include "reference/reference_raycast.h"
#include "render/renderer.h"
#include "transfer/transfer_function.h"
#include "view/footprint.h"

namespace {

using nlohmann::json;

struct HeldOut {
  double azimuth, elevation, zoom;
  int width, height;
};
const std::vector<HeldOut> kHeldOut = {{15, 20, 1, 256, 256},   {75, 20, 1, 256, 256},  {135, 50, 1, 256, 256},
                                       {195, 20, 1, 256, 256},  {255, -30, 1, 256, 256}, {315, 60, 1, 256, 256},
                                       {50, -10, 1.5, 384, 256}, {240, 35, 1.5, 384, 256}};

std::string preset_for(const std::string& dataset) {
  static const std::map<std::string, std::string> presets = {
      {"mrbrain", "mr-brain"}, {"engine", "engine"}, {"cthead", "ct-bone"}, {"aneurism", "aneurism-vessels"}};
  auto it = presets.find(dataset);
  return it == presets.end() ? "linear-grey" : it->second;
}

sw::View view_of(const HeldOut& h) {
  sw::View v;
  v.azimuth = h.azimuth;
  v.elevation = h.elevation;
  v.zoom = h.zoom;
  v.width = h.width;
  v.height = h.height;
  return v;
}

double ratio_off(double est, double measured) {  // >= 1: how many times off, either way
  if (measured <= 0 || est <= 0) return est == measured ? 1 : INFINITY;
  return std::max(est / measured, measured / est);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"bench_estimate: the per-frame error estimate against the measured error on held-out views"};
  std::string data = (sw::bench::repo_root().parent_path() / "shared" / "data").string();
  std::string datasets = "mrbrain,engine,cthead";
  std::string out = (sw::bench::repo_root() / "results" / "estimate.json").string();
  int threads = 0;
  app.add_option("--data", data, "folder of the data sets")->capture_default_str();
  app.add_option("--datasets", datasets, "comma-separated")->capture_default_str();
  app.add_option("--threads", threads, "reference threads for the held-out views (0 = all)")->capture_default_str();
  app.add_option("--json", out, "output")->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  json report = {{"held_out_views", json::array()}, {"datasets", json::array()}};
  for (const HeldOut& h : kHeldOut)
    report["held_out_views"].push_back({{"azimuth", h.azimuth}, {"elevation", h.elevation}, {"zoom", h.zoom},
                                        {"width", h.width}, {"height", h.height}});
  const sw::CalibrationOptions copt;
  report["calibration"] = {{"size", copt.size}, {"reference_step", copt.reference_step}, {"views", json::array()}};
  for (const auto& v : copt.views) report["calibration"]["views"].push_back({v.azimuth, v.elevation});

  std::stringstream list(datasets);
  for (std::string name; std::getline(list, name, ',');) {
    auto vol = std::make_shared<const sw::Volume>(sw::load_volume(data + "/" + name + ".json"));
    const std::string preset = preset_for(name);
    const sw::TransferFunction tf = sw::preset(preset);
    std::printf("%s (%s, %dx%dx%d)\n", name.c_str(), preset.c_str(), vol->dims[0], vol->dims[1], vol->dims[2]);
    const std::optional<sw::Calibration> cal = sw::calibrate(vol, tf, std::nullopt, copt);
    std::printf("  calibration: %.0f ms wall, %.0f ms CPU (reference %.0f ms), one thread\n", cal->wall_ms, cal->cpu_ms,
                cal->reference_cpu_ms);
    // Full-quality references of the held-out views.
    sw::ReferenceRaycaster caster(vol, tf);
    std::vector<sw::Image> refs;
    std::vector<double> coverage;
    for (const HeldOut& h : kHeldOut) {
      refs.push_back(caster.render(view_of(h), sw::ReferenceOptions{0.25, threads, std::nullopt}));
      coverage.push_back(sw::footprint_fraction(view_of(h), vol->dims, vol->spacing));
    }
    json rows = json::array();
    double worst_view = 1, worst_pooled = 1;
    std::string worst_view_at, worst_pooled_at;
    std::unique_ptr<sw::Renderer> renderer;
    std::vector<double> measured_pooled(cal->settings.size());
    for (size_t n = 0; n < cal->settings.size(); ++n) {
      const sw::SettingCalibration& c = cal->settings[n];
      if (!renderer || !c.setting.same_encoding(cal->settings[n - 1].setting)) {
        renderer = std::make_unique<sw::Renderer>(vol);
        renderer->set_transfer_function(tf);
      }
      sw::RenderOptions ro;
      c.setting.apply(ro);
      sw::ImageError pooled;
      double est_se = 0;  // estimated squared error summed over the held-out views' values
      json per_view = json::array();
      for (size_t k = 0; k < kHeldOut.size(); ++k) {
        const sw::ImageError e = sw::image_error(renderer->render(view_of(kHeldOut[k]), ro), refs[k]);
        pooled.add(e);
        const double est = sw::expected_rmse(c, coverage[k]);
        est_se += est * est * e.values;
        per_view.push_back({{"measured", e.rmse()}, {"estimated", est}});
        const double off = ratio_off(est, e.rmse());
        if (off > worst_view) {
          worst_view = off;
          worst_view_at = c.setting.to_json().dump() + " view " + std::to_string(k);
        }
      }
      const double est_pooled = std::sqrt(est_se / pooled.values);
      measured_pooled[n] = pooled.rmse();
      const double off = ratio_off(est_pooled, pooled.rmse());
      if (off > worst_pooled) {
        worst_pooled = off;
        worst_pooled_at = c.setting.to_json().dump();
      }
      std::printf("  ert %.2f min_opacity %.2f: calibration RMSE %6.3f, held out measured %6.3f, estimated %6.3f (x%.2f)\n",
                  c.setting.ert, c.setting.min_opacity, c.rmse, pooled.rmse(), est_pooled, est_pooled / pooled.rmse());
      rows.push_back({{"setting", c.setting.to_json()}, {"calibration_rmse", c.rmse}, {"calibration_cpu_ms", c.cpu_ms},
                      {"calibration_voxels", c.voxels}, {"measured", pooled.rmse()}, {"estimated", est_pooled},
                      {"per_view", per_view}});
    }
    // quality.max_rmse: the fastest setting whose estimate (at the pooled held-out coverage) is within the bound.
    double mean_cov = 0;
    for (double c : coverage) mean_cov += c / coverage.size();
    const double exact_est = sw::expected_rmse(cal->settings.front(), mean_cov);
    json picks = json::array();
    for (double factor : {0.9, 1.0, 1.1, 1.5, 2.0}) {
      const double bound = factor * exact_est;
      int pick = -1, best = 0;
      for (size_t n = 0; n < cal->settings.size(); ++n) {
        const double e = sw::expected_rmse(cal->settings[n], mean_cov);
        if (e < sw::expected_rmse(cal->settings[best], mean_cov)) best = static_cast<int>(n);
        if (e <= bound && (pick < 0 || cal->settings[n].cpu_ms < cal->settings[pick].cpu_ms)) pick = static_cast<int>(n);
      }
      const bool met = pick >= 0;
      if (!met) pick = best;
      const auto& c = cal->settings[pick];
      std::printf("  max_rmse %.3f: %s %s, measured %.3f (%s)\n", bound, met ? "met by" : "unmet, most accurate",
                  c.setting.to_json().dump().c_str(), measured_pooled[pick],
                  measured_pooled[pick] <= bound ? "within" : "OVER");
      picks.push_back({{"max_rmse", bound}, {"status", met ? "met" : "unmet"}, {"setting", c.setting.to_json()},
                       {"estimated", sw::expected_rmse(c, mean_cov)}, {"measured", measured_pooled[pick]},
                       {"within", measured_pooled[pick] <= bound}});
    }
    std::printf("  worst: pooled x%.2f (%s), single view x%.2f (%s)\n", worst_pooled, worst_pooled_at.c_str(), worst_view,
                worst_view_at.c_str());
    report["datasets"].push_back({{"name", name}, {"preset", preset}, {"dims", vol->dims},
                                  {"calibration_wall_ms", cal->wall_ms}, {"calibration_cpu_ms", cal->cpu_ms},
                                  {"calibration_reference_cpu_ms", cal->reference_cpu_ms}, {"settings", rows},
                                  {"worst_pooled_ratio", worst_pooled}, {"worst_pooled_at", worst_pooled_at},
                                  {"worst_view_ratio", worst_view}, {"worst_view_at", worst_view_at},
                                  {"max_rmse_picks", picks}});
  }
  std::ofstream(out) << report.dump(1) << "\n";
  std::printf("wrote %s\n", out.c_str());
  return 0;
}
