// factorization.cpp: principal axis, shear, translation and warp of a parallel view.
#include "view/factorization.h"

#include <algorithm>
#include <cmath>

namespace sw {

int principal_axis(Vec3 d) {
  double m[3] = {std::fabs(d.x), std::fabs(d.y), std::fabs(d.z)};
  double largest = std::max({m[0], m[1], m[2]});
  for (int a = 0; a < 3; ++a)
    if (m[a] >= largest * (1.0 - 1e-12)) return a;
  return 2;  // unreachable for a finite, non-zero direction
}

Vec3 view_dir_voxel(const Mat3& L) {
  // The voxel-space direction that keeps (c, r) fixed: L_row0 . d = L_row1 . d = 0, so
  // d = row0 x row1 (no inversion), oriented towards the camera (depth grows along d).
  Vec3 d = cross(L.row(0), L.row(1));
  if (dot(L.row(2), d) < 0) d = -1.0 * d;
  return d;
}

ViewFactorization factorize(const Affine3& ifv, std::array<int, 3> dims, Vec3 spacing) {
  ViewFactorization f;
  f.image_from_voxel = ifv;
  const Mat3& L = ifv.linear;
  const Vec3 d = view_dir_voxel(L);
  f.view_dir_voxel = d;

  int k = principal_axis(d);
  f.axis_k = k;
  f.axis_i = (k + 1) % 3;  // VolPack's cyclic permutation: k=z -> (i,j)=(x,y)
  f.axis_j = (k + 2) % 3;
  f.ni = dims[f.axis_i];
  f.nj = dims[f.axis_j];
  f.nk = dims[f.axis_k];

  // Rays are parallel to d, so moving one slice in k moves the ray by
  // d_i/d_k in i; a voxel of slice k must be shifted by the opposite amount
  // to line up with the voxel of slice 0 on the same ray:
  //   shear_i = -d_i / d_k,  shear_j = -d_j / d_k   (|shear| <= 1 as |d_k| is largest)
  double dk = d[k];
  f.shear_i = -d[f.axis_i] / dk;
  f.shear_j = -d[f.axis_j] / dk;
  // Make every slice offset non-negative.
  double span_k = std::max(0, f.nk - 1);
  f.trans_i = f.shear_i < 0 ? -f.shear_i * span_k : 0.0;
  f.trans_j = f.shear_j < 0 ? -f.shear_j * span_k : 0.0;
  // A slice contributes to pixels u in (offset_u - 1, offset_u + ni - 1]; the
  // largest offset is |shear_i| * (nk - 1), so this width holds every sample.
  f.inter_width = f.ni + static_cast<int>(std::ceil(std::fabs(f.shear_i) * span_k)) + 1;
  f.inter_height = f.nj + static_cast<int>(std::ceil(std::fabs(f.shear_j) * span_k)) + 1;

  // Front to back: the nearest slice has the largest depth. Along a ray a step
  // of +1 in k changes depth by L_row2 . (d / d_k), whose sign is sign(d_k)
  // since L_row2 . d > 0.
  f.front_is_high_k = dk > 0;

  // Opacity correction exponent: physical ray length per slice, in units of
  // the smallest voxel spacing (the length an unscaled transfer function
  // opacity refers to).
  Vec3 step_voxel{0, 0, 0};
  step_voxel[f.axis_i] = d[f.axis_i] / dk;
  step_voxel[f.axis_j] = d[f.axis_j] / dk;
  step_voxel[k] = 1.0;
  Vec3 step_phys{step_voxel.x * spacing.x, step_voxel.y * spacing.y, step_voxel.z * spacing.z};
  double ref = std::min({spacing.x, spacing.y, spacing.z});
  f.sample_length = length(step_phys) / ref;

  // Warp: for a voxel p, (c, r) = A (u - trans_i, v - trans_j) + (L_k - A shear) k + offset.
  // The k term vanishes by the choice of shear (A shear = L_k since L d = 0), so
  //   (c, r) = A (u, v) + offset_xy - A (trans_i, trans_j)
  // with A = [L_i L_j] restricted to the c, r rows. det A = (L_row0 x L_row1)_k = d_k != 0.
  Affine2 w;
  w.a = L.m[0][f.axis_i];
  w.b = L.m[0][f.axis_j];
  w.c = L.m[1][f.axis_i];
  w.d = L.m[1][f.axis_j];
  w.e = ifv.offset.x - (w.a * f.trans_i + w.b * f.trans_j);
  w.f = ifv.offset.y - (w.c * f.trans_i + w.d * f.trans_j);
  f.image_from_intermediate = w;
  return f;
}

}  // namespace sw
