// calibration_test.cpp: on a small phantom the calibrated estimate predicts the error measured at full size on
// views the calibration did not see, and the settings' errors and costs are ordered as they must be.
#include "engine/calibration.h"

#include <cmath>

#include <gtest/gtest.h>

#include "phantoms.h"
#include "reference/image_error.h"
#include "reference/reference_raycast.h"
#include "view/footprint.h"

namespace sw {
namespace {

// A near-opaque surface through the blobs (the hard case of docs/quality.md: cthead's bone).
TransferFunction surface_tf(bool shading) {
  TransferFunction tf = test::ramp_tf(true, shading);
  tf.opacity = {{70, 0.0}, {100, 0.9}, {255, 0.9}};
  return tf;
}

std::shared_ptr<const Volume> phantom() {
  return std::make_shared<const Volume>(test::make_blobs(40, 36, 28, {1, 1, 2}));
}

View held_out(double azimuth, double elevation, double zoom, int size) {
  View v;
  v.azimuth = azimuth;
  v.elevation = elevation;
  v.zoom = zoom;
  v.width = v.height = size;
  return v;
}

// The measured RMSE of `s` at full quality (reference step 0.25) and the calibration's estimate for the view.
struct Pair {
  double measured, estimated;
};
Pair measure(const std::shared_ptr<const Volume>& vol, const TransferFunction& tf, const Calibration& cal,
             const QualitySetting& s, const View& v) {
  Renderer renderer(vol);
  renderer.set_transfer_function(tf);
  RenderOptions ro;
  s.apply(ro);
  const Image img = renderer.render(v, ro);
  const Image ref = reference_raycast(*vol, tf, v, ReferenceOptions{0.25, 1, std::nullopt});
  return {image_error(img, ref).rmse(), expected_rmse(*cal.nearest(s), footprint_fraction(v, vol->dims, vol->spacing))};
}

TEST(Calibration, EstimateWithinAFactorOfTwoOnHeldOutViews) {
  const auto vol = phantom();
  for (bool shading : {false, true}) {
    const TransferFunction tf = surface_tf(shading);
    CalibrationOptions opt;
    opt.size = 48;
    const std::optional<Calibration> cal = calibrate(vol, tf, std::nullopt, opt);
    ASSERT_TRUE(cal);
    ASSERT_EQ(cal->settings.size(), calibration_candidates().size());
    // Held out: other directions, a larger image, a closer zoom, a non-square image.
    View wide = held_out(75, 20, 1, 96);
    wide.width = 128;
    for (const View& v : {held_out(15, 20, 1, 96), held_out(135, 50, 1.4, 96), held_out(255, -30, 1, 128), wide})
      for (const QualitySetting& s :
           {QualitySetting{1, 0}, QualitySetting{0.8f, 0}, QualitySetting{0.95f, 0.05f}, QualitySetting{1, 0, 2}}) {
        const Pair p = measure(vol, tf, *cal, s, v);
        SCOPED_TRACE(testing::Message() << "shading " << shading << " az " << v.azimuth << " el " << v.elevation
                                        << " zoom " << v.zoom << " ert " << s.ert << " min_opacity " << s.min_opacity
                                        << ": measured " << p.measured << ", estimated " << p.estimated);
        EXPECT_GT(p.measured, 0.5);  // the phantom has a real error to predict
        EXPECT_LT(p.estimated, 2 * p.measured);
        EXPECT_GT(p.estimated, p.measured / 2);
      }
  }
}

TEST(Calibration, CheaperSettingsCompositeFewerVoxelsAndTheExactOneIsFirst) {
  CalibrationOptions opt;
  opt.size = 32;
  const std::optional<Calibration> cal = calibrate(phantom(), surface_tf(false), std::nullopt, opt);
  ASSERT_TRUE(cal);
  const SettingCalibration& exact = cal->settings.front();
  EXPECT_EQ(exact.setting, (QualitySetting{1, 0}));
  for (const SettingCalibration& c : cal->settings) {
    // Interpolated slices composite more than the same setting on the voxel slices alone.
    if (c.setting.slice_samples == 1) EXPECT_LE(c.voxels, exact.voxels) << c.setting.to_json().dump();
    else EXPECT_GT(c.voxels, cal->nearest({c.setting.ert, c.setting.min_opacity, 1})->voxels) << c.setting.to_json();
    EXPECT_GT(c.cpu_ms, 0);
    EXPECT_GE(c.mse_covered, 0);
  }
  EXPECT_GT(cal->reference_cpu_ms, 0);
  EXPECT_EQ(cal->nearest(QualitySetting{0.96f, 0.02f})->setting, (QualitySetting{0.95f, 0.01f}));
}

TEST(Calibration, StopsWhenAsked) {
  int renders = 0;
  EXPECT_FALSE(calibrate(phantom(), surface_tf(false), std::nullopt, CalibrationOptions{},
                         [&] { return ++renders < 3; }));
  EXPECT_EQ(renders, 3);
}

}  // namespace
}  // namespace sw
