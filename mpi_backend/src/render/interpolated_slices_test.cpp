// interpolated_slices_test.cpp: slices interpolated along the coarsest axis: the cap, slabs that
// equal the whole volume bit for bit, the schema's limit, and a lower error against the reference.
#include "render/interpolated_slices.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <memory>

#include "phantoms.h"
#include "protocol/request_schema.h"
#include "reference/reference_raycast.h"
#include "render/renderer.h"

namespace sw {
namespace {

TEST(InterpolatedSlices, SamplesAreCappedAtTheSpacingRatio) {
  EXPECT_EQ(coarsest_axis({1, 1, 2}), 2);
  EXPECT_EQ(coarsest_axis({2.5, 1, 1}), 0);
  EXPECT_EQ(coarsest_axis({1, 1, 1}), 0);
  EXPECT_EQ(effective_slice_samples({1, 1, 2}, 1), 1);
  EXPECT_EQ(effective_slice_samples({1, 1, 2}, 2), 2);
  EXPECT_EQ(effective_slice_samples({1, 1, 2}, 4), 2) << "1:1:2 data reaches the smallest spacing at 2";
  EXPECT_EQ(effective_slice_samples({0.5, 0.5, 1.5}, 4), 3);
  EXPECT_EQ(effective_slice_samples({1, 1, 1}, 4), 1) << "isotropic data is unchanged";
  EXPECT_EQ(effective_slice_samples({1, 1, 1.9}, 2), 1);
  EXPECT_THROW(effective_slice_samples({1, 1, 2}, 0), std::invalid_argument);
  EXPECT_THROW(effective_slice_samples({1, 1, 2}, kMaxSliceSamples + 1), std::invalid_argument);
  const SchemaRange r = schema_range("quality.slice_samples");  // the request's limit is this one
  EXPECT_TRUE(r.contains(1) && r.contains(kMaxSliceSamples));
  EXPECT_FALSE(r.contains(0) || r.contains(kMaxSliceSamples + 1));
}

// A volume of distinct values (so every tap shows), spacing coarse along `axis`.
Volume ramp_volume(Vec3 spacing) {
  Volume v = test::make_volume(7, 5, 6, 0, spacing);
  for (size_t n = 0; n < v.data.size(); ++n) v.data[n] = float((n * 37) % 251);
  return v;
}

TEST(InterpolatedSlices, NewSlicesLieOnTheLinearFieldAndKeepTheCentre) {
  for (int axis = 0; axis < 3; ++axis) {
    Vec3 spacing{1, 1, 1};
    spacing[axis] = 3;
    const Volume v = ramp_volume(spacing);
    const Volume w = interpolate_slices(v, 3);
    std::array<int, 3> want = v.dims;
    want[axis] = (v.dims[axis] - 1) * 3 + 1;
    ASSERT_EQ(w.dims, want);
    EXPECT_DOUBLE_EQ(w.spacing[axis], 1.0);
    // Physical extent between the first and last voxel centres is unchanged.
    EXPECT_DOUBLE_EQ((w.dims[axis] - 1) * w.spacing[axis], (v.dims[axis] - 1) * v.spacing[axis]);
    for (int z = 0; z < w.dims[2]; ++z)
      for (int y = 0; y < w.dims[1]; ++y)
        for (int x = 0; x < w.dims[0]; ++x) {
          int p[3] = {x, y, z};
          const int lo = p[axis] / 3, t = p[axis] % 3;
          int a[3] = {x, y, z}, b[3] = {x, y, z};
          a[axis] = lo;
          b[axis] = t ? lo + 1 : lo;
          const double va = v.at(a[0], a[1], a[2]), vb = v.at(b[0], b[1], b[2]);
          ASSERT_NEAR(w.at(x, y, z), va + (vb - va) * t / 3.0, 1e-4) << "axis " << axis;
          if (t == 0) ASSERT_EQ(w.at(x, y, z), v.at(a[0], a[1], a[2])) << "voxel slices are kept exactly";
        }
  }
}

// A rank's slab (with its halo), interpolated from the file slices source_slices names, holds the
// whole interpolated volume's slices bit for bit, for every slab boundary.
TEST(InterpolatedSlices, SlabsEqualTheWholeVolumeBitForBit) {
  for (int axis : {0, 2}) {
    Vec3 spacing{1, 1, 1};
    spacing[axis] = 2;
    const Volume v = ramp_volume(spacing);
    const Volume whole = interpolate_slices(v, 2);
    const int nz = whole.dims[2];
    for (int z0 = 0; z0 < nz; ++z0)
      for (int z1 = z0 + 1; z1 <= nz; ++z1) {
        int s0 = 0, s1 = 0;
        source_slices(axis, 2, v.dims[2], z0, z1, &s0, &s1);
        ASSERT_TRUE(s0 >= 0 && s1 <= v.dims[2] && s0 < s1);
        Volume src = v;
        src.dims[2] = s1 - s0;
        src.data.assign(v.data.begin() + v.index(0, 0, s0), v.data.begin() + v.index(0, 0, 0) + v.index(0, 0, s1));
        const Volume slab = interpolate_slices(src, s0, axis, 2, z0, z1);
        ASSERT_EQ(slab.data.size(), size_t(whole.dims[0]) * whole.dims[1] * (z1 - z0));
        EXPECT_EQ(std::memcmp(slab.data.data(), whole.data.data() + whole.index(0, 0, z0),
                              slab.data.size() * sizeof(float)),
                  0)
            << "axis " << axis << " slices " << z0 << ".." << z1;
      }
  }
}

// An opaque shaded ball with a soft edge on 1:1:2 voxels: against the reference ray caster,
// interpolated slices lower the error of views along z (more samples per ray: the banding) and
// across z (finer sampling inside the slices).
TEST(InterpolatedSlices, LowerTheErrorAgainstTheReferenceOnAnAnisotropicBall) {
  auto vol = std::make_shared<Volume>(test::make_volume(40, 40, 20, 0, {1, 1, 2}));
  for (int z = 0; z < 20; ++z)
    for (int y = 0; y < 40; ++y)
      for (int x = 0; x < 40; ++x) {
        const double r = std::sqrt((x - 19.5) * (x - 19.5) + (y - 19.5) * (y - 19.5) + 4 * (z - 9.5) * (z - 9.5));
        vol->data[vol->index(x, y, z)] = static_cast<float>(std::clamp(255 * (15 - r) / 4, 0.0, 255.0));
      }
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  tf.opacity = {{60, 0.0}, {140, 1.0}};
  tf.color = {{60, {0.8, 0.7, 0.55}}, {140, {1.0, 0.97, 0.88}}};
  tf.shading.enabled = true;
  tf.shading.specular = 0.3;
  tf.shading.shininess = 20;
  Renderer r(vol);
  r.set_transfer_function(tf);
  ReferenceRaycaster ref(vol, tf);
  double se[2] = {0, 0}, n = 0;
  for (const auto& [az, el] : std::vector<std::pair<double, double>>{{10, 15}, {80, 10}, {200, 30}}) {
    View view;
    view.azimuth = az;
    view.elevation = el;
    view.width = view.height = 64;
    const Image want = ref.render(view, {});
    for (int s = 0; s < 2; ++s) {
      RenderOptions o;
      o.slice_samples = s + 1;
      const Image got = r.render(view, o);
      for (size_t p = 0; p < want.rgba.size(); p += 4)
        for (int c = 0; c < 3; ++c) {
          const double d = 255.0 * (std::clamp(got.rgba[p + c], 0.0f, 1.0f) - std::clamp(want.rgba[p + c], 0.0f, 1.0f));
          se[s] += d * d;
          if (s == 0) n += 1;
        }
    }
  }
  const double rmse1 = std::sqrt(se[0] / n), rmse2 = std::sqrt(se[1] / n);
  std::printf("ball RMSE: slice_samples 1: %.3f, 2: %.3f\n", rmse1, rmse2);
  EXPECT_LT(rmse2, 0.85 * rmse1) << "measured 5.63 -> 4.26";
}

}  // namespace
}  // namespace sw
