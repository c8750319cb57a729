// factorization_test.cpp: the shear-warp factorization reproduces image_from_voxel.
#include "view/factorization.h"

#include <gtest/gtest.h>

#include <random>

#include "view/view.h"

namespace sw {
namespace {

// warp(shear(p)) == image_from_voxel(p) in (c, r), for the corners and random points.
void expect_reproduces(const View& view, std::array<int, 3> dims, Vec3 spacing) {
  Affine3 ifv = image_from_voxel(view, dims, spacing);
  ViewFactorization f = factorize(ifv, dims, spacing);
  EXPECT_LE(std::fabs(f.shear_i), 1.0 + 1e-9);
  EXPECT_LE(std::fabs(f.shear_j), 1.0 + 1e-9);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> unit(0, 1);
  for (int n = 0; n < 20; ++n) {
    Vec3 p{unit(rng) * (dims[0] - 1), unit(rng) * (dims[1] - 1), unit(rng) * (dims[2] - 1)};
    double i = p[f.axis_i], j = p[f.axis_j], k = p[f.axis_k];
    double u = i + f.offset_u(0) + f.shear_i * k, v = j + f.offset_v(0) + f.shear_j * k;
    EXPECT_GE(u, -1e-9);
    EXPECT_GE(v, -1e-9);
    EXPECT_LT(u, f.inter_width - 1 + 1e-9);
    EXPECT_LT(v, f.inter_height - 1 + 1e-9);
    double c, r;
    f.image_from_intermediate.apply(u, v, &c, &r);
    Vec3 want = ifv.apply(p);
    EXPECT_NEAR(c, want.x, 1e-9 * (1 + std::fabs(want.x)));
    EXPECT_NEAR(r, want.y, 1e-9 * (1 + std::fabs(want.y)));
  }
}

TEST(Factorization, ReproducesViewMatrixForRandomViews) {
  std::mt19937 rng(12345);
  std::uniform_real_distribution<double> angle(-360, 360);
  std::uniform_int_distribution<int> dim(1, 300);
  std::uniform_real_distribution<double> sp(0.3, 3);
  for (int n = 0; n < 500; ++n) {
    View v;
    v.azimuth = angle(rng);
    v.elevation = angle(rng);
    v.roll = angle(rng);
    v.width = 200 + n % 300;
    v.height = 150 + n % 200;
    v.zoom = 0.5 + (n % 7) * 0.3;
    expect_reproduces(v, {dim(rng), dim(rng), dim(rng)}, {sp(rng), sp(rng), sp(rng)});
  }
}

TEST(Factorization, PrincipalAxisFollowsTheView) {
  std::array<int, 3> dims{64, 64, 64};
  View v;
  EXPECT_EQ(factorize(image_from_voxel(v, dims, {1, 1, 1}), dims, {1, 1, 1}).axis_k, 2);  // looking along z
  v.azimuth = 90;
  EXPECT_EQ(factorize(image_from_voxel(v, dims, {1, 1, 1}), dims, {1, 1, 1}).axis_k, 0);  // along x
  v.azimuth = 0;
  v.elevation = 90;
  EXPECT_EQ(factorize(image_from_voxel(v, dims, {1, 1, 1}), dims, {1, 1, 1}).axis_k, 1);  // along y
}

TEST(Factorization, FortyFiveDegreeTiesAreDeterministicAndFinite) {
  std::array<int, 3> dims{50, 60, 70};
  for (double az : {45.0, 135.0, 225.0, 315.0, -45.0}) {
    for (double el : {0.0, 35.26438968275466, 45.0}) {
      View v;
      v.azimuth = az;
      v.elevation = el;
      ViewFactorization a = factorize(image_from_voxel(v, dims, {1, 1, 1}), dims, {1, 1, 1});
      ViewFactorization b = factorize(image_from_voxel(v, dims, {1, 1, 1}), dims, {1, 1, 1});
      EXPECT_EQ(a.axis_k, b.axis_k);
      EXPECT_TRUE(std::isfinite(a.shear_i) && std::isfinite(a.shear_j) && std::isfinite(a.sample_length));
      EXPECT_LE(std::fabs(a.shear_i), 1.0 + 1e-9);
      EXPECT_LE(std::fabs(a.shear_j), 1.0 + 1e-9);
      expect_reproduces(v, dims, {1, 1, 1});
    }
  }
  // az = 45 about y: |d_x| == |d_z| exactly in exact arithmetic; ties go to the lower axis (x).
  View v;
  v.azimuth = 45;
  EXPECT_EQ(factorize(image_from_voxel(v, dims, {1, 1, 1}), dims, {1, 1, 1}).axis_k, 0);
  EXPECT_EQ(principal_axis({1, 1, 1}), 0);
  EXPECT_EQ(principal_axis({0, -1, 1}), 1);
}

TEST(Factorization, SampleLengthAccountsForSpacing) {
  std::array<int, 3> dims{32, 32, 16};
  View v;  // looking along z; spacing z = 2: each slice is two reference lengths thick
  ViewFactorization f = factorize(image_from_voxel(v, dims, {1, 1, 2}), dims, {1, 1, 2});
  EXPECT_EQ(f.axis_k, 2);
  EXPECT_NEAR(f.sample_length, 2.0, 1e-12);
  v.azimuth = 20;  // oblique, z still principal (tan 20 < 1/2): 2 / cos(20)
  f = factorize(image_from_voxel(v, dims, {1, 1, 2}), dims, {1, 1, 2});
  EXPECT_EQ(f.axis_k, 2);
  EXPECT_NEAR(f.sample_length, 2.0 / std::cos(20 * M_PI / 180), 1e-12);
}

TEST(View, ValidationNamesTheField) {
  View v;
  v.azimuth = std::nan("");
  try {
    validate_view(v);
    FAIL() << "NaN azimuth accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("azimuth"), std::string::npos);
  }
  v = View{};
  v.width = 100000;
  EXPECT_THROW(validate_view(v), std::invalid_argument);
  v = View{};
  v.zoom = -1;
  EXPECT_THROW(validate_view(v), std::invalid_argument);
  v = View{};
  v.elevation = INFINITY;
  EXPECT_THROW(validate_view(v), std::invalid_argument);
  v = View{};
  Mat3 mirror = Mat3::diagonal({-1, 1, 1});
  v.rotation = mirror;
  EXPECT_THROW(validate_view(v), std::invalid_argument);
}

}  // namespace
}  // namespace sw
