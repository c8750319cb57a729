// calibration.cpp: every candidate setting and the reference on the calibration views.
#include "engine/calibration.h"

#include <chrono>
#include <cmath>
#include <ctime>
#include <limits>

#include "reference/image_error.h"
#include "reference/reference_raycast.h"
#include "view/footprint.h"

namespace sw {

void QualitySetting::apply(RenderOptions& o) const {
  o.ert_threshold = ert;
  o.min_opacity = min_opacity;
  o.slice_samples = slice_samples;
}

nlohmann::json QualitySetting::to_json() const {
  // The float knobs as the decimals they were written as (0.99f is 0.9900000095 in double).
  auto decimal = [](float x) { return std::round(double(x) * 1e6) / 1e6; };
  return {{"ert", decimal(ert)}, {"min_opacity", decimal(min_opacity)}, {"slice_samples", slice_samples}};
}

const std::vector<QualitySetting>& calibration_candidates() {
  // The settings docs/quality.md measures: early termination at 1 (exact) to 0.8, the
  // transparency thresholds 0 (exact), 0.01 and 0.05, and one interpolated slice between voxel slices.
  static const std::vector<QualitySetting> list = [] {
    std::vector<QualitySetting> out;
    for (int slice_samples : {1, 2})
      for (float min_opacity : {0.0f, 0.01f, 0.05f})
        for (float ert : {1.0f, 0.99f, 0.95f, 0.9f, 0.8f}) out.push_back({ert, min_opacity, slice_samples});
    return out;
  }();
  return list;
}

double setting_distance(const QualitySetting& a, const QualitySetting& b) {
  return std::fabs(a.ert - b.ert) + std::fabs(a.min_opacity - b.min_opacity) + std::abs(a.slice_samples - b.slice_samples);
}

const SettingCalibration* Calibration::nearest(const QualitySetting& s) const {
  const SettingCalibration* best = nullptr;
  for (const SettingCalibration& c : settings)
    if (!best || setting_distance(c.setting, s) < setting_distance(best->setting, s)) best = &c;
  return best;
}

double expected_rmse(const SettingCalibration& c, double coverage) {
  return std::sqrt(c.mse_covered * std::clamp(coverage, 0.0, 1.0));
}

double thread_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

std::optional<Calibration> calibrate(std::shared_ptr<const Volume> volume, const TransferFunction& tf,
                                     std::optional<bool> shading, const CalibrationOptions& options,
                                     const std::function<bool()>& proceed) {
  const auto wall0 = std::chrono::steady_clock::now();
  const double cpu0 = thread_cpu_ms();
  auto stopped = [&proceed] { return proceed && !proceed(); };
  Calibration cal;
  cal.dims = volume->dims;
  std::vector<View> views;
  double covered_values = 0;  // colour values inside the footprints, over every view
  for (const CalibrationView& cv : options.views) {
    View v;
    v.azimuth = cv.azimuth;
    v.elevation = cv.elevation;
    v.width = v.height = options.size;
    views.push_back(v);
    covered_values += 3.0 * footprint_fraction(v, volume->dims, volume->spacing) * v.width * v.height;
  }
  // The reference once per view.
  std::vector<Image> reference;
  {
    ReferenceRaycaster caster(volume, tf);
    ReferenceOptions ro;
    ro.step = options.reference_step;
    ro.threads = 1;  // this thread: the calibration runs beside the frames, not across the cores
    ro.shading = shading;
    const double r0 = thread_cpu_ms();
    for (const View& v : views) {
      if (stopped()) return std::nullopt;
      reference.push_back(caster.render(v, ro));
    }
    cal.reference_cpu_ms = thread_cpu_ms() - r0;
  }
  // Consecutive candidates with the same encoding share a renderer.
  const std::vector<QualitySetting>& candidates = calibration_candidates();
  cal.settings.resize(candidates.size());
  std::unique_ptr<Renderer> renderer;
  for (size_t n = 0; n < candidates.size(); ++n) {
    const QualitySetting& s = candidates[n];
    if (!renderer || !s.same_encoding(candidates[n - 1])) {
      renderer = std::make_unique<Renderer>(volume);
      renderer->set_transfer_function(tf);
      RenderOptions warm;
      s.apply(warm);
      warm.shading = shading;
      for (const View& v : views) {  // builds the encodings of the views' axes, untimed
        if (stopped()) return std::nullopt;
        renderer->render(v, warm);
      }
    }
    SettingCalibration& c = cal.settings[n];
    c.setting = s;
    RenderOptions ro;
    s.apply(ro);
    ro.shading = shading;
    ImageError pooled;
    for (size_t k = 0; k < views.size(); ++k) {
      if (stopped()) return std::nullopt;
      RenderStats st;
      const double t0 = thread_cpu_ms();
      const Image img = renderer->render(views[k], ro, &st);
      c.cpu_ms += thread_cpu_ms() - t0;
      c.voxels += double(st.voxels_composited);
      pooled.add(img, reference[k]);
    }
    c.rmse = pooled.rmse();
    c.mse_covered = covered_values > 0 ? pooled.squared / covered_values : 0;
  }
  cal.wall_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - wall0).count();
  cal.cpu_ms = thread_cpu_ms() - cpu0;
  return cal;
}

}  // namespace sw
