// testing.h: view factorizations for the partition tests (header only, used by *_test.cpp).
#pragma once

#include <array>
#include <cmath>
#include <random>

#include "view/factorization.h"
#include "view/view.h"

namespace sw::test {

// A factorization with given dims (i, j, k) and shears, built with the same
// translation and size rules as factorize(); the warp is the identity, so final
// pixel (c, r) reads the intermediate image at (c + 0.5, r + 0.5).
inline ViewFactorization sheared_factorization(int ni, int nj, int nk, double shear_i, double shear_j,
                                               bool front_is_high_k = true) {
  ViewFactorization f;
  f.ni = ni;
  f.nj = nj;
  f.nk = nk;
  f.shear_i = shear_i;
  f.shear_j = shear_j;
  double span_k = std::max(0, nk - 1);
  f.trans_i = shear_i < 0 ? -shear_i * span_k : 0.0;
  f.trans_j = shear_j < 0 ? -shear_j * span_k : 0.0;
  f.inter_width = ni + static_cast<int>(std::ceil(std::fabs(shear_i) * span_k)) + 1;
  f.inter_height = nj + static_cast<int>(std::ceil(std::fabs(shear_j) * span_k)) + 1;
  f.front_is_high_k = front_is_high_k;
  f.image_from_intermediate = Affine2{};  // identity
  return f;
}

// The factorization of a real view of a volume.
inline ViewFactorization view_factorization(const View& v, std::array<int, 3> dims, Vec3 spacing) {
  return factorize(image_from_voxel(v, dims, spacing), dims, spacing);
}

// A random view: azimuth, elevation, roll uniform, image 64..160 pixels, zoom 0.5..2.
inline View random_view(std::mt19937& rng) {
  std::uniform_real_distribution<double> ang(-180.0, 180.0), zoom(0.5, 2.0);
  std::uniform_int_distribution<int> size(64, 160);
  View v;
  v.azimuth = ang(rng);
  v.elevation = ang(rng) / 2;
  v.roll = ang(rng);
  v.zoom = zoom(rng);
  v.width = size(rng);
  v.height = size(rng);
  return v;
}

}  // namespace sw::test
