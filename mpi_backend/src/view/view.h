// view.h: the camera (parallel projection) and the full image_from_voxel transform.
//
// Convention (right-handed, documented in docs/conventions.md):
//   - world space: the volume, scaled by its spacing and centred at the origin,
//     is turned by R = R_z(roll) R_x(elevation) R_y(azimuth), each a right-hand
//     rotation about a world axis (or by an explicit 3x3 rotation);
//   - the camera sits on +z looking towards -z; image right = +x, image up = +y;
//   - image space: column c, row r, continuous coordinates with pixel (c, r)
//     covering [c, c+1) x [r, r+1) and its centre at (c+0.5, r+0.5); row 0 is the
//     top; depth = world z (larger is nearer the camera);
//   - at zoom 1 the image's shorter side spans sqrt(2) times the volume's
//     largest physical extent.
#pragma once

#include <array>
#include <optional>

#include "geom/vec.h"

namespace sw {

// View Definition
struct View {
  double azimuth = 0;              // degrees, right-hand about world +y
  double elevation = 0;            // degrees, right-hand about world +x
  double roll = 0;                 // degrees, right-hand about world +z
  std::optional<Mat3> rotation;    // explicit world_from_volume rotation; overrides the angles
  double zoom = 1;                 // magnification, > 0
  int width = 256;                 // output pixels
  int height = 256;                // output pixels

  Mat3 world_from_volume_rotation() const;
};

// Validates a view; throws std::invalid_argument naming the field and its limit.
void validate_view(const View& v);

// image_from_voxel: voxel index (x, y, z) -> (column, row, depth) in image space.
Affine3 image_from_voxel(const View& view, std::array<int, 3> dims, Vec3 spacing);

}  // namespace sw
