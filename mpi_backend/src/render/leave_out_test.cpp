// leave_out_test.cpp: every skip of the serial renderer leaves the image unchanged (leave_out.h):
// bit for bit where it is exact, within its bound where it is not (early termination below 1).
#include "render/leave_out.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <string>

#include "phantoms.h"
#include "render/renderer.h"

namespace sw {
namespace {

// One view per principal axis and an oblique one (the axis each falls on is checked).
struct NamedView {
  const char* name;
  double azimuth, elevation;
  int axis;  // expected principal axis
};
const NamedView kViews[] = {{"z", 15, 10, 2}, {"x", 80, 15, 0}, {"y", 20, 75, 1}, {"oblique", 40, 35, -1}};

View view_of(const NamedView& nv) {
  View v;
  v.azimuth = nv.azimuth;
  v.elevation = nv.elevation;
  v.width = 72;
  v.height = 64;
  return v;
}

bool bitwise_equal(const Image& a, const Image& b) {
  return a.width == b.width && a.height == b.height && a.rgba.size() == b.rgba.size() &&
         std::memcmp(a.rgba.data(), b.rgba.data(), a.rgba.size() * sizeof(float)) == 0;
}

// An anisotropic phantom with empty space around it (transparent runs) and opaque cores (early termination).
std::shared_ptr<const Volume> phantom() {
  return std::make_shared<Volume>(test::make_blobs(40, 34, 28, {1, 1, 1.6}));
}

// Dense: the same TF at alpha 1 inside the blobs, so rays saturate.
TransferFunction opaque_ramp(bool colour, bool shading) {
  TransferFunction tf = test::ramp_tf(colour, shading);
  tf.opacity = {{10, 0.0}, {60, 0.9}, {255, 1.0}};
  return tf;
}

double max_diff(const Image& a, const Image& b) {
  double m = 0;
  for (size_t n = 0; n < std::min(a.rgba.size(), b.rgba.size()); ++n)
    m = std::max(m, double(std::fabs(a.rgba[n] - b.rgba[n])));
  return m;
}

// Renders every view twice, skip on (production) and off (leave_out changed by `off`), on two
// renderers (each keeps its own caches); checks the images are identical (or, with a tolerance,
// within it) and `worked` on the stats.
void expect_exact(const TransferFunction& tf, const RenderOptions& base, const std::function<void(LeaveOut&)>& off,
                  const std::function<void(const RenderStats& on, const RenderStats& off)>& worked,
                  double tolerance = 0) {
  Renderer with(phantom()), without(phantom());
  with.set_transfer_function(tf);
  without.set_transfer_function(tf);
  RenderOptions b = base;
  off(b.leave_out);
  for (const NamedView& nv : kViews) {
    RenderStats sa, sb;
    const Image a = with.render(view_of(nv), base, &sa);
    const Image c = without.render(view_of(nv), b, &sb);
    if (nv.axis >= 0) {
      EXPECT_EQ(sa.principal_axis, nv.axis) << nv.name;
    }
    if (tolerance == 0) {
      EXPECT_TRUE(bitwise_equal(a, c)) << nv.name;
    } else {
      EXPECT_LE(max_diff(a, c), tolerance) << nv.name;
      EXPECT_EQ(to_rgba8(a), to_rgba8(c)) << nv.name;
    }
    EXPECT_GT(sa.voxels_composited, 0u) << nv.name;  // the image is not empty
    worked(sa, sb);
  }
}

TEST(LeaveOut, TransparentRunsAreExact) {
  for (bool colour : {false, true})
    expect_exact(test::ramp_tf(colour, colour), {}, [](LeaveOut& l) { l.transparent_runs = false; },
                 [](const RenderStats& on, const RenderStats& off) {
                   EXPECT_LT(on.rle_voxels, off.rle_voxels / 2);   // most of the phantom is empty
                   EXPECT_EQ(off.rle_voxels, uint64_t(40) * 34 * 28);  // every voxel encoded
                 });
}

// At threshold 1 a skipped pixel has alpha >= 1, so what lies behind adds (1 - alpha) S: nothing
// at alpha = 1, but a float sum can round a pixel's alpha a few ulps past 1, and then the pixels
// composited without the skip move by (1 - alpha) S, about 1e-7 (seen on CThead: not bitwise,
// identical in 8 bits). The bound: 16 ulps of 1.
TEST(LeaveOut, OpaquePixelsAtThresholdOneDifferOnlyByRounding) {
  RenderOptions ert1;
  ert1.ert_threshold = 1.0f;
  for (bool colour : {false, true})
    expect_exact(opaque_ramp(colour, colour), ert1, [](LeaveOut& l) { l.opaque_pixels = false; },
                 [](const RenderStats& on, const RenderStats& off) {
                   EXPECT_GT(on.pixels_skipped_opaque, 0u);
                   EXPECT_EQ(off.pixels_skipped_opaque, 0u);
                   EXPECT_GE(off.voxels_composited, on.voxels_composited);
                 },
                 16 * 1.2e-7);
}

TEST(LeaveOut, UnshadedRecordsAreExact) {
  for (bool colour : {false, true})
    expect_exact(test::ramp_tf(colour, false), {}, [](LeaveOut& l) { l.unshaded_records = false; },
                 [](const RenderStats& on, const RenderStats& off) {
                   // {class, normal} records are twice the class-only ones.
                   EXPECT_EQ(off.rle_voxels, on.rle_voxels);
                   EXPECT_GT(off.rle_bytes, on.rle_bytes + on.rle_voxels);
                 });
}

TEST(LeaveOut, GreyChannelsAreExact) {
  for (bool shading : {false, true})
    expect_exact(test::ramp_tf(false, shading), {}, [](LeaveOut& l) { l.grey_channels = false; },
                 [](const RenderStats& on, const RenderStats& off) {
                   EXPECT_EQ(on.channels, 2);
                   EXPECT_EQ(off.channels, 4);
                 });
}

TEST(LeaveOut, CachedClassificationIsExact) {
  // Views in sequence on one renderer each: the second and later frames change only the view.
  int frame = 0;
  expect_exact(test::ramp_tf(true, true), {}, [](LeaveOut& l) { l.cached_classification = false; },
               [&frame](const RenderStats& on, const RenderStats& off) {
                 if (frame++ > 0) {
                   EXPECT_EQ(on.classify_ms, 0.0);  // cached: not classified again
                 }
                 EXPECT_GT(off.classify_ms, 0.0);                  // forced: classified every frame
               });
  EXPECT_EQ(frame, 4);
}

// Early termination below 1 is not exact: a pixel stops once its alpha reaches t, so what lies
// behind adds at most (1 - t) of a premultiplied channel in [0, 1] (I + (1 - I_alpha) S with
// I_alpha >= t and S <= 1 - the rest of the ray's own opacity); the bilinear warp is a convex
// combination of such pixels, so the bound holds for every final channel.
TEST(LeaveOut, OpaquePixelsBelowOneStayWithinTheirBound) {
  for (float t : {0.95f, 0.8f}) {
    Renderer with(phantom()), without(phantom());
    const TransferFunction tf = opaque_ramp(true, true);
    with.set_transfer_function(tf);
    without.set_transfer_function(tf);
    RenderOptions on, off;
    on.ert_threshold = off.ert_threshold = t;
    off.leave_out.opaque_pixels = false;
    for (const NamedView& nv : kViews) {
      RenderStats sa;
      const Image a = with.render(view_of(nv), on, &sa);
      const Image b = without.render(view_of(nv), off);
      double worst = 0;
      for (size_t n = 0; n < a.rgba.size(); ++n) worst = std::max(worst, double(std::fabs(a.rgba[n] - b.rgba[n])));
      EXPECT_GT(sa.pixels_skipped_opaque, 0u) << nv.name;
      EXPECT_GT(worst, 0.0) << nv.name << " t=" << t;  // it does leave something out
      EXPECT_LE(worst, 1.0 - t + 1e-5) << nv.name << " t=" << t;
    }
  }
}

}  // namespace
}  // namespace sw
