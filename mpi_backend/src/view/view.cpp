// view.cpp: the camera transform image_from_voxel.
#include "view/view.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace sw {

Mat3 View::world_from_volume_rotation() const {
  if (rotation) return *rotation;
  // R = R_z(roll) R_x(elevation) R_y(azimuth): azimuth is applied first.
  return rotation_z(roll) * rotation_x(elevation) * rotation_y(azimuth);
}

void validate_view(const View& v) {
  auto finite_angle = [](double a, const char* name) {
    if (!std::isfinite(a) || std::fabs(a) > 1e6)
      throw std::invalid_argument(std::string(name) + " must be a finite angle in degrees with |value| <= 1e6");
  };
  finite_angle(v.azimuth, "azimuth");
  finite_angle(v.elevation, "elevation");
  finite_angle(v.roll, "roll");
  if (!std::isfinite(v.zoom) || v.zoom <= 0 || v.zoom > 1000)
    throw std::invalid_argument("zoom must be finite and in (0, 1000]");
  if (v.width < 1 || v.width > 8192) throw std::invalid_argument("width must be in [1, 8192]");
  if (v.height < 1 || v.height > 8192) throw std::invalid_argument("height must be in [1, 8192]");
  if (v.rotation) {
    const Mat3& r = *v.rotation;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        if (!std::isfinite(r.m[i][j])) throw std::invalid_argument("rotation must have finite entries");
    Mat3 rtr = transpose(r) * r;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        if (std::fabs(rtr.m[i][j] - (i == j ? 1.0 : 0.0)) > 1e-3)
          throw std::invalid_argument("rotation must be orthonormal (R^T R = I within 1e-3)");
    if (determinant(r) < 0) throw std::invalid_argument("rotation must have determinant +1 (no mirroring)");
  }
}

Affine3 image_from_voxel(const View& view, std::array<int, 3> dims, Vec3 spacing) {
  // world = R * S * (voxel - centre); the centre of voxel indices is (dims-1)/2.
  double extent = 0;
  for (int a = 0; a < 3; ++a) extent = std::max(extent, dims[a] * spacing[a]);
  if (!(extent > 0)) extent = 1;
  // Pixels per world unit: the shorter side spans sqrt(2) * largest extent at zoom 1.
  double scale = view.zoom * std::min(view.width, view.height) / (std::sqrt(2.0) * extent);
  // image = F * world + (W/2, H/2, 0) with F = diag(scale, -scale, 1) (row 0 at the top).
  Mat3 image_from_world = Mat3::diagonal({scale, -scale, 1.0});
  Mat3 lin = image_from_world * view.world_from_volume_rotation() * Mat3::diagonal(spacing);
  Vec3 centre{(dims[0] - 1) * 0.5, (dims[1] - 1) * 0.5, (dims[2] - 1) * 0.5};
  Affine3 r;
  r.linear = lin;
  r.offset = Vec3{view.width * 0.5, view.height * 0.5, 0.0} - lin * centre;
  return r;
}

}  // namespace sw
