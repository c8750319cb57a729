// calibration.h: what each quality setting costs in image error and time, for one data set and transfer function.
//
// The pool reports an expected error on every frame (engine/error_estimate.h). It comes from
// this calibration: a few reduced views (small images at zoom 1, the reference ray caster at a
// coarser step), each rendered with every candidate quality setting by the serial shear-warp
// renderer (which every exact parallel method reproduces, docs/quality.md) and by the reference.
// Per setting it keeps the mean squared error per colour value of a pixel inside the volume's
// footprint (view/footprint.h), pooled over the views, and the thread CPU time of its renders.
//
// Why a small image measures the full-size error: the shear-warp warp samples the intermediate
// image bilinearly at each final pixel centre, and the reference casts one ray per pixel centre,
// so a smaller image at the same zoom samples the same continuous error field at fewer points.
// Pixels outside the footprint are background in both images, so a frame's expected squared
// error is the footprint's share of its pixels times the calibrated error per covered pixel.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "render/renderer.h"
#include "render/volume.h"
#include "transfer/transfer_function.h"

namespace sw {

// QualitySetting Definition: the request's quality knobs the calibration varies (quality.* on the wire).
struct QualitySetting {
  float ert = 1.0f;          // early ray termination threshold, 1 = exact
  float min_opacity = 0.0f;  // transparency threshold, 0 = exact
  int slice_samples = 1;     // samples per voxel slice along the coarsest axis (render/interpolated_slices.h)

  void apply(RenderOptions& o) const;
  nlohmann::json to_json() const;  // {"ert", "min_opacity", "slice_samples"}: the wire names
  bool operator==(const QualitySetting& o) const {
    return ert == o.ert && min_opacity == o.min_opacity && slice_samples == o.slice_samples;
  }
  // Settings that differ only in ERT share a renderer's encodings (the others change what is encoded).
  bool same_encoding(const QualitySetting& o) const {
    return min_opacity == o.min_opacity && slice_samples == o.slice_samples;
  }
};

// The candidates, the exact setting first. A new knob is one more loop line here (and its field above).
const std::vector<QualitySetting>& calibration_candidates();

// Distance between two settings in the knobs' own units (the nearest candidate answers for a setting
// that is not one of them).
double setting_distance(const QualitySetting& a, const QualitySetting& b);

struct CalibrationView {
  double azimuth = 0, elevation = 0;  // degrees
};

struct CalibrationOptions {
  int size = 96;                 // calibration images are size x size pixels at zoom 1
  double reference_step = 0.5;   // reference ray caster step, smallest spacings (the full-quality one is 0.25)
  // Views on both sides and all three principal axes; the benchmark holds out others (bench_estimate).
  std::vector<CalibrationView> views = {{40, 25}, {110, -15}, {200, 60}, {290, 10}};
};

// SettingCalibration Definition: one candidate's measured error and cost.
struct SettingCalibration {
  QualitySetting setting;
  double mse_covered = 0;  // squared error (0..255) per colour value of a footprint pixel, pooled over the views
  double rmse = 0;         // RMSE of the calibration images themselves (all their pixels)
  double cpu_ms = 0;       // thread CPU time of its renders, summed over the views (composite + warp)
  double voxels = 0;       // voxels composited, summed over the views (a cost measure free of timing noise)
};

// Calibration Definition
struct Calibration {
  std::vector<SettingCalibration> settings;  // in calibration_candidates() order
  double wall_ms = 0;                        // the whole calibration
  double cpu_ms = 0;                         // its thread CPU time
  double reference_cpu_ms = 0;               // of which the reference renders
  std::array<int, 3> dims{0, 0, 0};          // the volume it ran on (a bounded copy may be downsampled)

  // The calibrated setting nearest to `s` (setting_distance), or null when empty.
  const SettingCalibration* nearest(const QualitySetting& s) const;
};

// Expected RMSE (0..255) of a frame whose footprint covers `coverage` of its pixels.
double expected_rmse(const SettingCalibration& c, double coverage);

// Runs the calibration on the calling thread. `shading` overrides the TF's switch, as a request's
// `shading` does. `proceed` (null: always) is called before every render; it may wait (the pool
// calibrates only while no request is in flight) and returns false to stop: the result is then null.
std::optional<Calibration> calibrate(std::shared_ptr<const Volume> volume, const TransferFunction& tf,
                                     std::optional<bool> shading, const CalibrationOptions& options,
                                     const std::function<bool()>& proceed = nullptr);

// Thread CPU time of the calling thread, ms (CLOCK_THREAD_CPUTIME_ID: a preempted thread is not charged).
double thread_cpu_ms();

}  // namespace sw
