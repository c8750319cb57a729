// factorization.h: shear-warp factorization of image_from_voxel (Lacroute & Levoy 1994).
//
// Letter sets: x/y/z voxel (object) axes; i/j/k the permuted axes with k the
// principal viewing axis; u/v the intermediate (sheared) image; c/r the final
// image's column and row.
//
// A voxel (i, j, k) lands in the intermediate image at
//     u = i + shear_i * k + trans_i,   v = j + shear_j * k + trans_j      (shear)
// and the intermediate image maps to the final image by one 2D affine map
//     (c, r) = image_from_intermediate(u, v)                             (warp)
// so that image_from_voxel restricted to (c, r) equals warp o shear.
#pragma once

#include <cmath>

#include <array>

#include "geom/vec.h"

namespace sw {

// ViewFactorization Definition
struct ViewFactorization {
  int axis_k = 2, axis_i = 0, axis_j = 1;  // object axes (0=x,1=y,2=z) playing k, i, j
  int ni = 0, nj = 0, nk = 0;               // volume size along i, j, k (voxels)
  double shear_i = 0, shear_j = 0;          // intermediate-image offset per slice, |.| <= 1
  double trans_i = 0, trans_j = 0;          // offsets that make every u, v >= 0
  int inter_width = 0, inter_height = 0;    // intermediate image size covering every bilinear footprint
  bool front_is_high_k = false;             // front-to-back order runs k from nk-1 down to 0
  double sample_length = 1;                 // ray length per slice step / reference length (min spacing)
  Affine2 image_from_intermediate;          // the warp
  Affine3 image_from_voxel;                 // the full view transform it was factored from
  Vec3 view_dir_voxel;                      // viewing direction in voxel space (unnormalized, towards the camera)

  // Offset of slice k in the intermediate image (u, v of voxel (0, 0, k)).
  double offset_u(int k) const { return shear_i * k + trans_i; }
  double offset_v(int k) const { return shear_j * k + trans_j; }
  // Slice k's offset split as the resampling uses it: the whole pixels (io, jo = floor) and the
  // fractions left (fu, fv in [0, 1), float: the bilinear weights are formed from them).
  struct Shift {
    int io, jo;
    float fu, fv;
  };
  Shift shift(int k) const {
    const double ou = offset_u(k), ov = offset_v(k);
    const int io = static_cast<int>(std::floor(ou)), jo = static_cast<int>(std::floor(ov));
    return {io, jo, static_cast<float>(ou - io), static_cast<float>(ov - jo)};
  }
  // k of the n-th slice in front-to-back order.
  int slice_at(int n) const { return front_is_high_k ? nk - 1 - n : n; }
  // Voxel axis sizes permuted: dims_ijk[0] = ni, ...
  std::array<int, 3> dims_ijk() const { return {ni, nj, nk}; }
};

// Principal axis of a viewing direction: the axis with the largest |component|.
// Exact ties (45 degree views) resolve to the lowest-numbered axis among those
// whose magnitude is within a relative 1e-12 of the largest, so views that are
// equal in exact arithmetic but differ by round-off pick the same axis.
int principal_axis(Vec3 view_dir_voxel);

// The viewing direction in voxel space (unnormalized, towards the camera) of image_from_voxel's linear
// part: the direction that keeps (c, r) fixed (ViewFactorization::view_dir_voxel).
Vec3 view_dir_voxel(const Mat3& linear);

// Factors image_from_voxel for a volume of dims (x, y, z) and spacing.
ViewFactorization factorize(const Affine3& image_from_voxel, std::array<int, 3> dims, Vec3 spacing);

}  // namespace sw
