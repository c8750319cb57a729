// interpolated_slices_test.cpp: slices interpolated along the coarsest axis: the cap, slabs that
// equal the whole volume bit for bit, the schema's limit, and a lower error against the reference;
// the interpolated slices' normals from the voxels' gradients (interpolated_normals).
#include "render/interpolated_slices.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <vector>
#include <memory>

#include "composite_by_hand.h"
#include "phantoms.h"
#include "protocol/request_schema.h"
#include "reference/reference_raycast.h"
#include "render/classification.h"
#include "render/renderer.h"
#include "render/rle.h"
#include "render/slice_compositing.h"
#include "render/warp.h"

namespace sw {
namespace {

// The z slab of v that interpolated slices [z0, z1) along `axis` read (source_normal_slices, slice_samples
// 2), as a volume of its own; *s0 is its first slice in v.
Volume source_slab(const Volume& v, int axis, int z0, int z1, int* s0) {
  int s1 = 0;
  source_normal_slices(axis, 2, v.dims[2], z0, z1, s0, &s1);
  if (!(*s0 >= 0 && s1 <= v.dims[2] && *s0 < s1)) {
    ADD_FAILURE() << "source slices " << *s0 << ".." << s1 << " for slices " << z0 << ".." << z1;
    return Volume{};
  }
  Volume src = v;
  src.dims[2] = s1 - *s0;
  src.data.assign(v.data.begin() + v.index(0, 0, *s0), v.data.begin() + v.index(0, 0, 0) + v.index(0, 0, s1));
  return src;
}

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
          if (t == 0) {
            ASSERT_EQ(w.at(x, y, z), v.at(a[0], a[1], a[2])) << "voxel slices are kept exactly";
          }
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

// A ball with a 2-voxel soft edge whose values are not linear (so central differences of the
// interpolated volume differ from the interpolated gradients); `coarse` is the 2 mm axis.
Volume soft_ball(int coarse) {
  std::array<int, 3> n{40, 40, 40};
  n[coarse] = 20;
  Vec3 spacing{1, 1, 1};
  spacing[coarse] = 2;
  Volume v = test::make_volume(n[0], n[1], n[2], 0, spacing);
  for (int z = 0; z < n[2]; ++z)
    for (int y = 0; y < n[1]; ++y)
      for (int x = 0; x < n[0]; ++x) {
        const double p[3] = {(x - (n[0] - 1) / 2.0) * spacing.x, (y - (n[1] - 1) / 2.0) * spacing.y,
                             (z - (n[2] - 1) / 2.0) * spacing.z};
        const double r = std::sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
        v.data[v.index(x, y, z)] = static_cast<float>(std::clamp(255 * (15 - r) / 2, 0.0, 255.0));
      }
  return v;
}

TEST(InterpolatedNormals, VoxelSlicesKeepTheirNormalsAndSlabsEqualTheWholeVolume) {
  for (int axis : {0, 2}) {
    const Volume v = soft_ball(axis);
    const std::vector<uint16_t> orig = compute_normals(v), whole = interpolated_normals(v, 2);
    const Volume iv = interpolate_slices(v, 2);
    ASSERT_EQ(whole.size(), iv.voxel_count());
    const std::vector<uint16_t> own = compute_normals(iv);
    size_t voxel_equal = 0, voxel_total = 0, between_differ = 0;
    for (int z = 0; z < iv.dims[2]; ++z)
      for (int y = 0; y < iv.dims[1]; ++y)
        for (int x = 0; x < iv.dims[0]; ++x) {
          const int p[3] = {x, y, z};
          const size_t o = iv.index(x, y, z);
          if (p[axis] % 2 == 0) {  // a voxel slice
            int q[3] = {x, y, z};
            q[axis] /= 2;
            ++voxel_total;
            voxel_equal += whole[o] == orig[v.index(q[0], q[1], q[2])];
          } else {
            between_differ += whole[o] != own[o];
          }
        }
    EXPECT_EQ(voxel_equal, voxel_total) << "axis " << axis << ": voxel slices keep compute_normals' codes";
    EXPECT_GT(between_differ, 100u) << "axis " << axis << ": the new slices' normals are not their own differences";
    const int nz = iv.dims[2];
    for (int z0 = 0; z0 < nz; z0 += 3)
      for (int z1 = z0 + 1; z1 <= nz; z1 += 4) {
        int s0 = 0;
        const Volume src = source_slab(v, axis, z0, z1, &s0);
        const std::vector<uint16_t> slab = interpolated_normals(src, s0, v.dims[2], axis, 2, z0, z1);
        const size_t plane = size_t(iv.dims[0]) * iv.dims[1];
        ASSERT_EQ(slab.size(), plane * (z1 - z0));
        EXPECT_TRUE(std::equal(slab.begin(), slab.end(), whole.begin() + plane * z0))
            << "axis " << axis << " slices " << z0 << ".." << z1;
      }
  }
}

// Central-difference gradient of voxel (x, y, z) in physical units, one-sided at the borders, written
// out here (not gradient_at) for the magnitude tests.
std::array<double, 3> hand_gradient(const Volume& v, int x, int y, int z) {
  const int p[3] = {x, y, z};
  const double h[3] = {v.spacing.x, v.spacing.y, v.spacing.z};
  std::array<double, 3> g{};
  for (int a = 0; a < 3; ++a) {
    int lo[3] = {x, y, z}, hi[3] = {x, y, z};
    lo[a] = std::max(0, p[a] - 1);
    hi[a] = std::min(v.dims[a] - 1, p[a] + 1);
    if (hi[a] == lo[a]) continue;
    g[a] = (double(v.data[v.index(hi[0], hi[1], hi[2])]) - double(v.data[v.index(lo[0], lo[1], lo[2])])) /
           ((hi[a] - lo[a]) * h[a]);
  }
  return g;
}

// gradient_magnitudes is the length of the central differences; interpolated_gradient_magnitudes is
// it at the voxel slices, the length of the two voxels' gradients interpolated (not the mean of their
// lengths) between them, and slabs equal the whole volume bit for bit.
TEST(GradientMagnitudes, AreTheLengthsOfTheCentralDifferencesAndOfTheirInterpolation) {
  for (int axis : {0, 2}) {
    Volume v = soft_ball(axis);
    for (size_t o = 0; o < v.data.size(); o += 7) v.data[o] += float(o % 13);  // not only radial gradients
    const std::vector<float> m = gradient_magnitudes(v);
    ASSERT_EQ(m.size(), v.voxel_count());
    size_t nonzero = 0;
    for (int z = 0; z < v.dims[2]; ++z)
      for (int y = 0; y < v.dims[1]; ++y)
        for (int x = 0; x < v.dims[0]; ++x) {
          const std::array<double, 3> g = hand_gradient(v, x, y, z);
          const double want = std::sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
          ASSERT_NEAR(m[v.index(x, y, z)], want, 1e-5 * std::max(1.0, want)) << x << " " << y << " " << z;
          nonzero += want > 1;
        }
    EXPECT_GT(nonzero, v.voxel_count() / 4);
    const Volume iv = interpolate_slices(v, 2);
    const std::vector<float> im = interpolated_gradient_magnitudes(v, 2);
    ASSERT_EQ(im.size(), iv.voxel_count());
    size_t not_mean = 0;
    for (int z = 0; z < iv.dims[2]; ++z)
      for (int y = 0; y < iv.dims[1]; ++y)
        for (int x = 0; x < iv.dims[0]; ++x) {
          int q[3] = {x, y, z};
          const float got = im[iv.index(x, y, z)];
          if (q[axis] % 2 == 0) {
            q[axis] /= 2;
            ASSERT_EQ(got, m[v.index(q[0], q[1], q[2])]) << "voxel slice";
            continue;
          }
          int r[3] = {q[0], q[1], q[2]};
          q[axis] /= 2;
          r[axis] = q[axis] + 1;
          const std::array<double, 3> ga = hand_gradient(v, q[0], q[1], q[2]), gb = hand_gradient(v, r[0], r[1], r[2]);
          const double g[3] = {(ga[0] + gb[0]) / 2, (ga[1] + gb[1]) / 2, (ga[2] + gb[2]) / 2};
          const double want = std::sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
          ASSERT_NEAR(got, want, 1e-5 * std::max(1.0, want));
          const double mean = (m[v.index(q[0], q[1], q[2])] + m[v.index(r[0], r[1], r[2])]) / 2;
          not_mean += std::fabs(mean - want) > 1e-3 * std::max(1.0, want);
        }
    EXPECT_GT(not_mean, 100u) << "between the slices: the interpolated gradient's length";
    const int nz = iv.dims[2];
    for (int z0 = 0; z0 < nz; z0 += 5)
      for (int z1 = z0 + 1; z1 <= nz; z1 += 6) {
        int s0 = 0;
        const Volume src = source_slab(v, axis, z0, z1, &s0);
        const std::vector<float> slab = interpolated_gradient_magnitudes(src, s0, v.dims[2], axis, 2, z0, z1);
        const size_t plane = size_t(iv.dims[0]) * iv.dims[1];
        ASSERT_EQ(slab.size(), plane * (z1 - z0));
        EXPECT_TRUE(std::equal(slab.begin(), slab.end(), im.begin() + plane * z0))
            << "axis " << axis << " slices " << z0 << ".." << z1;
      }
  }
}

// Shear-warp of `vol` with the given normal codes (the serial pipeline by hand), 64x64.
Image render_with_normals(const Volume& vol, const TransferFunction& tf, const View& view,
                          const std::vector<uint16_t>& normals) {
  const test::ComposedByHand c = test::composite_by_hand(vol, tf, view, normals, 0.0f, 1.0f);
  Image out(view.width, view.height);
  warp_intermediate(c.inter, c.f, WarpOwnership{}, out);
  return out;
}

// The same shaded ball, slice_samples 2: shading the new slices with the interpolated gradients (what
// Renderer::render does) lowers the error against the reference (whose normals are the interpolated
// gradients) below the interpolated volume's own central differences.
TEST(InterpolatedNormals, LowerTheErrorOfInterpolatedSlicesOnAShadedBall) {
  auto vol = std::make_shared<Volume>(soft_ball(2));
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  tf.opacity = {{60, 0.0}, {140, 1.0}};
  tf.color = {{60, {0.9, 0.85, 0.72}}, {140, {0.9, 0.85, 0.72}}};
  tf.shading.enabled = true;
  tf.shading.specular = 0.3;
  tf.shading.shininess = 20;
  ReferenceRaycaster ref(vol, tf);
  const Volume iv = interpolate_slices(*vol, 2);
  const std::vector<uint16_t> own = compute_normals(iv), lerped = interpolated_normals(*vol, 2);
  Renderer r(vol);
  r.set_transfer_function(tf);
  double se[2] = {0, 0}, n = 0;
  for (const auto& [az, el] : std::vector<std::pair<double, double>>{{10, 15}, {80, 10}, {200, 30}, {30, 70}}) {
    View view;
    view.azimuth = az;
    view.elevation = el;
    view.width = view.height = 64;
    const Image want = ref.render(view, {});
    RenderOptions o;
    o.slice_samples = 2;
    const Image by_renderer = r.render(view, o), mine = render_with_normals(iv, tf, view, lerped);
    ASSERT_EQ(by_renderer.rgba, mine.rgba) << "the Renderer shades interpolated slices with interpolated gradients";
    const Image got[2] = {render_with_normals(iv, tf, view, own), mine};
    for (int s = 0; s < 2; ++s)
      for (size_t p = 0; p < want.rgba.size(); p += 4)
        for (int c = 0; c < 3; ++c) {
          const double d = 255.0 * (std::clamp(got[s].rgba[p + c], 0.0f, 1.0f) - std::clamp(want.rgba[p + c], 0.0f, 1.0f));
          se[s] += d * d;
          if (s == 0) n += 1;
        }
  }
  const double own_rmse = std::sqrt(se[0] / n), lerped_rmse = std::sqrt(se[1] / n);
  std::printf("ball RMSE, slice_samples 2: own central differences %.3f, interpolated gradients %.3f\n", own_rmse,
              lerped_rmse);
  EXPECT_LT(lerped_rmse, 0.9 * own_rmse) << "measured 6.19 -> 4.81";
}

}  // namespace
}  // namespace sw
