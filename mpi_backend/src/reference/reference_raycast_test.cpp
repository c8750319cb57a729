// reference_raycast_test.cpp: the reference ray caster integrates a constant volume analytically,
// puts markers where image_from_voxel and the shear-warp renderer put them, and agrees with shear-warp
// on smooth data (up to the shear-warp's approximations).
#include "reference/reference_raycast.h"

#include <gtest/gtest.h>

#include <cmath>

#include "phantoms.h"
#include "render/renderer.h"

namespace sw {
namespace {

using test::fill_box;
using test::make_volume;

// Constant opacity `alpha` per reference length for every value, white.
TransferFunction constant_tf(double alpha) {
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  tf.opacity = {{0, alpha}, {255, alpha}};
  tf.color = {{0, {1, 1, 1}}};
  return tf;
}

// Physical path length through the centred box of extents e along unit direction u (volume space),
// for the ray through the centre.
double centre_path(Vec3 e, Vec3 u) {
  double t = 1e300;
  for (int a = 0; a < 3; ++a)
    if (std::fabs(u[a]) > 1e-15) t = std::min(t, 0.5 * e[a] / std::fabs(u[a]));
  return 2 * t;
}

TEST(ReferenceRaycast, ConstantSlabTransmittanceIsAnalytic) {
  const Vec3 spacing{1, 1, 2};
  Volume vol = make_volume(40, 30, 24, 100, spacing);  // extents 40 x 30 x 48
  const Vec3 extent{40, 30, 48};
  for (double alpha : {0.01, 0.05, 0.3, 0.9}) {
    const TransferFunction tf = constant_tf(alpha);
    ReferenceRaycaster rc(std::make_shared<Volume>(vol), tf);
    for (double step : {0.25, 0.1, 1.0}) {
      // az 0: along z, every covered pixel sees 48; az 30: z-limited; az 60 el 10: x-limited (and oblique in y).
      for (auto [az, el] : std::vector<std::array<double, 2>>{{0, 0}, {30, 0}, {60, 10}, {200, -25}}) {
        View v;
        v.azimuth = az;
        v.elevation = el;
        v.width = v.height = 41;  // odd: the centre pixel's ray goes through the volume centre
        ReferenceOptions o;
        o.step = step;
        Image img = rc.render(v, o);
        // The ray runs along world -Z; in volume (physical) space along R^T e_z.
        const Vec3 u = transpose(v.world_from_volume_rotation()) * Vec3{0, 0, 1};
        const double path = centre_path(extent, u);  // physical length
        const double want = 1 - std::pow(1 - alpha, path / 1.0);  // reference length = smallest spacing = 1
        const float* px = img.pixel(20, 20);
        SCOPED_TRACE("alpha " + std::to_string(alpha) + " step " + std::to_string(step) + " az " +
                     std::to_string(az) + " el " + std::to_string(el));
        EXPECT_NEAR(px[3], want, 1e-4);
        EXPECT_NEAR(px[0], want, 1e-4) << "white, premultiplied: colour = alpha";
        if (az == 0 && el == 0) {
          // Every pixel whose centre projects inside the box's footprint sees the full depth.
          for (int r = 0; r < v.height; ++r)
            for (int c = 0; c < v.width; ++c) {
              const Affine3 a = image_from_voxel(v, vol.dims, vol.spacing);
              const double c0 = a.apply({-0.5, 0, 0}).x, c1 = a.apply({39.5, 0, 0}).x;
              const double r0 = a.apply({0, 29.5, 0}).y, r1 = a.apply({0, -0.5, 0}).y;
              const double cc = c + 0.5, rr = r + 0.5;
              if (cc > c0 + 1e-9 && cc < c1 - 1e-9 && rr > r0 + 1e-9 && rr < r1 - 1e-9) {
                ASSERT_NEAR(img.pixel(c, r)[3], 1 - std::pow(1 - alpha, 48.0), 1e-4) << c << "," << r;
              } else if (cc < c0 - 1e-9 || cc > c1 + 1e-9 || rr < r0 - 1e-9 || rr > r1 + 1e-9) {
                ASSERT_EQ(img.pixel(c, r)[3], 0.0f) << c << "," << r;
              }
            }
        }
      }
    }
  }
}

// Alpha-weighted centroid (c, r) of the pixels where channel ch dominates, image coordinates.
bool centroid(const Image& img, int ch, double* cx, double* cy) {
  double s = 0, sx = 0, sy = 0;
  for (int r = 0; r < img.height; ++r)
    for (int c = 0; c < img.width; ++c) {
      const float* p = img.pixel(c, r);
      const double w = p[ch] - std::max(p[(ch + 1) % 3], p[(ch + 2) % 3]);
      if (w <= 0.02) continue;
      s += w;
      sx += w * (c + 0.5);
      sy += w * (r + 0.5);
    }
  if (!(s > 0)) return false;
  *cx = sx / s;
  *cy = sy / s;
  return true;
}

TEST(ReferenceRaycast, MarkersLandWhereShearWarpAndTheCameraPutThem) {
  // A grey core and one opaque red marker 13 voxels out along +x, +y
  // or +z (one volume per marker: with post-classification, interpolating
  // between two marker values would draw the lower marker's colour as a rim
  // around the higher one).
  const Vec3 centres[3] = {{33, 20, 20}, {20, 33, 20}, {20, 20, 33}};
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  // The core (40) is grey, 0.5 per voxel (0.998 over its 9 voxels); the marker
  // (200) opaque red. The marker's thin shell through 30..80 is nearly transparent, so the
  // reference sees red there, not the core's grey iso-surface.
  tf.opacity = {{20, 0}, {30, 0.5}, {60, 0.5}, {80, 1}};
  tf.color = {{0, {0.3, 0.3, 0.3}}, {60, {0.3, 0.3, 0.3}}, {80, {1, 0, 0}}};
  for (Vec3 spacing : {Vec3{1, 1, 1}, Vec3{1, 1.5, 2}}) {
    for (int m = 0; m < 3; ++m) {
      Volume vol = make_volume(41, 41, 41, 0, spacing);
      fill_box(vol, 16, 25, 16, 25, 16, 25, 40);  // core
      const Vec3 c = centres[m];
      fill_box(vol, int(c.x) - 1, int(c.x) + 2, int(c.y) - 1, int(c.y) + 2, int(c.z) - 1, int(c.z) + 2, 200);
      ReferenceRaycaster rc(std::make_shared<Volume>(vol), tf);
      Renderer sw(std::make_shared<Volume>(vol));
      sw.set_transfer_function(tf);
      for (auto [az, el] : std::vector<std::array<double, 2>>{
               {0, 0}, {90, 0}, {180, 0}, {270, 0}, {0, 90}, {0, -90}, {30, 20}, {-50, -35}}) {
        View v;
        v.azimuth = az;
        v.elevation = el;
        v.width = v.height = 96;
        const Image ref = rc.render(v, ReferenceOptions{});
        const Image sws = sw.render(v, RenderOptions{});
        SCOPED_TRACE("spacing z " + std::to_string(spacing.z) + " az " + std::to_string(az) + " el " +
                     std::to_string(el) + " marker " + std::to_string(m));
        const Vec3 axis{m == 0 ? 1.0 : 0, m == 1 ? 1.0 : 0, m == 2 ? 1.0 : 0};
        const Vec3 w = v.world_from_volume_rotation() * axis;  // world direction of the marker
        double rx, ry, sx, sy;
        const bool ref_seen = centroid(ref, 0, &rx, &ry), sw_seen = centroid(sws, 0, &sx, &sy);
        if (w.z < -0.99) {  // straight behind the core
          EXPECT_FALSE(ref_seen) << "reference shows a marker that is behind the core";
          EXPECT_FALSE(sw_seen) << "shear-warp shows a marker that is behind the core";
          continue;
        }
        ASSERT_TRUE(ref_seen);
        ASSERT_TRUE(sw_seen);
        const Vec3 want = image_from_voxel(v, vol.dims, vol.spacing).apply(c);
        EXPECT_NEAR(rx, want.x, 0.25);
        EXPECT_NEAR(ry, want.y, 0.25);
        EXPECT_NEAR(rx, sx, 0.25);
        EXPECT_NEAR(ry, sy, 0.25);
      }
    }
  }
}

TEST(ReferenceRaycast, SingleVoxelLandsOnItsProjectedCentre) {
  Volume vol = make_volume(21, 17, 13, 0, {1, 1.25, 1.5});
  vol.data[vol.index(12, 7, 7)] = 255;  // near the centre (10, 8, 6): in frame at zoom 3
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  tf.opacity = {{0, 0}, {255, 0.8}};
  tf.color = {{0, {1, 1, 1}}};
  ReferenceRaycaster rc(std::make_shared<Volume>(vol), tf);
  Renderer sw(std::make_shared<Volume>(vol));
  sw.set_transfer_function(tf);
  for (auto [az, el] : std::vector<std::array<double, 2>>{{0, 0}, {37, 12}, {100, -40}, {225, 70}}) {
    View v;
    v.azimuth = az;
    v.elevation = el;
    v.zoom = 3;
    v.width = 120;
    v.height = 100;
    const Vec3 want = image_from_voxel(v, vol.dims, vol.spacing).apply({12, 7, 7});
    double cx[2], cy[2];
    int n = 0;
    for (const Image& img : {rc.render(v, ReferenceOptions{}), sw.render(v, RenderOptions{})}) {
      double s = 0, sx = 0, sy = 0;
      for (int r = 0; r < img.height; ++r)
        for (int c = 0; c < img.width; ++c) {
          const double a = img.pixel(c, r)[3];
          s += a;
          sx += a * (c + 0.5);
          sy += a * (r + 0.5);
        }
      ASSERT_GT(s, 0);
      cx[n] = sx / s;
      cy[n] = sy / s;
      ++n;
    }
    SCOPED_TRACE("az " + std::to_string(az) + " el " + std::to_string(el));
    EXPECT_NEAR(cx[0], want.x, 0.2) << "reference";
    EXPECT_NEAR(cy[0], want.y, 0.2) << "reference";
    EXPECT_NEAR(cx[1], want.x, 0.2) << "shear-warp";
    EXPECT_NEAR(cy[1], want.y, 0.2) << "shear-warp";
  }
}

// Same transfer function semantics (premultiplied colour, opacity correction,
// two-sided Blinn-Phong from the gradient): on a smooth phantom the two
// renderers differ only by the shear-warp's approximations (pre-classified
// bilinear resampling, one sample per slice, 2-D warp, quantised normals).
TEST(ReferenceRaycast, AgreesWithShearWarpOnSmoothData) {
  Volume vol = test::make_blobs(48, 40, 36, {1, 1.2, 1.5});
  for (bool shading : {false, true}) {
    TransferFunction tf = test::ramp_tf(true, shading);
    ReferenceRaycaster rc(std::make_shared<Volume>(vol), tf);
    Renderer sw(std::make_shared<Volume>(vol));
    sw.set_transfer_function(tf);
    for (auto [az, el] : std::vector<std::array<double, 2>>{{0, 0}, {33, 21}, {120, -30}}) {
      View v;
      v.azimuth = az;
      v.elevation = el;
      v.width = v.height = 80;
      const Image ref = rc.render(v, ReferenceOptions{});
      const Image sws = sw.render(v, RenderOptions{});
      double se = 0, mean_ref = 0;
      for (size_t q = 0; q < ref.rgba.size(); ++q) {
        se += std::pow(double(ref.rgba[q]) - sws.rgba[q], 2);
        mean_ref += ref.rgba[q];
      }
      const double rmse = std::sqrt(se / ref.rgba.size()), mean = mean_ref / ref.rgba.size();
      SCOPED_TRACE("shading " + std::to_string(shading) + " az " + std::to_string(az));
      EXPECT_GT(mean, 0.02) << "the phantom must be visible";
      EXPECT_LT(rmse, 0.02) << "mean " << mean;  // about 0.01 measured
    }
  }
}

TEST(ReferenceRaycast, RejectsBadStep) {
  Volume vol = make_volume(4, 4, 4, 1);
  ReferenceOptions o;
  o.step = 0;
  EXPECT_THROW(reference_raycast(vol, constant_tf(0.1), View{}, o), std::invalid_argument);
}

}  // namespace
}  // namespace sw
