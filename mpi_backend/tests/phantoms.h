// phantoms.h: small synthetic volumes and transfer functions for tests.
#pragma once

#include <memory>

#include "transfer/transfer_function.h"
#include "render/volume.h"

namespace sw::test {

// An nx x ny x nz u8 volume filled with `fill`; value_range is forced to [0, 255]
// so class index == voxel value.
inline Volume make_volume(int nx, int ny, int nz, float fill = 0, Vec3 spacing = {1, 1, 1}) {
  Volume v;
  v.dims = {nx, ny, nz};
  v.spacing = spacing;
  v.dtype = ScalarType::u8;
  v.data.assign(size_t(nx) * ny * nz, fill);
  v.value_range = {0, 255};
  v.name = "phantom";
  return v;
}

inline void fill_box(Volume& v, int x0, int x1, int y0, int y1, int z0, int z1, float value) {
  for (int z = z0; z < z1; ++z)
    for (int y = y0; y < y1; ++y)
      for (int x = x0; x < x1; ++x) v.data[v.index(x, y, z)] = value;
}

// Absolute-domain TF: opacity `alpha` for values >= threshold (a step), 0 below; grey.
inline TransferFunction step_tf(double threshold, double alpha, bool shading = false) {
  TransferFunction tf;
  tf.name = "test-step";
  tf.domain = TfDomain::absolute;
  tf.opacity = {{threshold - 0.5, 0.0}, {threshold - 0.5, alpha}};
  tf.color = {{0, {1, 1, 1}}};
  tf.shading.enabled = shading;
  return tf;
}

// A random-ish smooth phantom: a few overlapping balls of different values.
inline Volume make_blobs(int nx, int ny, int nz, Vec3 spacing = {1, 1, 1}) {
  Volume v = make_volume(nx, ny, nz, 0, spacing);
  const double cx[3] = {0.3, 0.6, 0.5}, cy[3] = {0.4, 0.5, 0.7}, cz[3] = {0.5, 0.3, 0.6}, rad[3] = {0.3, 0.25, 0.2};
  for (int z = 0; z < nz; ++z)
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x) {
        double val = 0;
        for (int b = 0; b < 3; ++b) {
          double dx = (x + 0.5) / nx - cx[b], dy = (y + 0.5) / ny - cy[b], dz = (z + 0.5) / nz - cz[b];
          double r = std::sqrt(dx * dx + dy * dy + dz * dz) / rad[b];
          if (r < 1) val += 120 * (1 - r) + 40 * b;
        }
        v.data[v.index(x, y, z)] = static_cast<float>(std::min(255.0, std::floor(val)));
      }
  return v;
}

// A semi-transparent colour ramp over [0, 255] (absolute domain), optionally shaded.
inline TransferFunction ramp_tf(bool colour, bool shading) {
  TransferFunction tf;
  tf.name = "test-ramp";
  tf.domain = TfDomain::absolute;
  tf.opacity = {{10, 0.0}, {255, 0.6}};
  if (colour) tf.color = {{0, {1, 0.2, 0.1}}, {128, {0.2, 1, 0.3}}, {255, {0.1, 0.3, 1}}};
  else tf.color = {{0, {0.2, 0.2, 0.2}}, {255, {1, 1, 1}}};
  tf.shading.enabled = shading;
  return tf;
}

}  // namespace sw::test
