// crop_clip.cpp: crop box and clip planes as per-line voxel intervals.
#include "render/crop_clip.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

namespace sw {

namespace {

// Voxel index `idx` of an axis of n voxels is inside [min, max] by its centre.
bool crop_keeps(int idx, int n, double min, double max) {
  const double u = (idx + 0.5) / n;
  return u >= min && u <= max;
}

}  // namespace

VoxelRegion::VoxelRegion(std::array<int, 3> dims, Vec3 spacing, const CropBox& crop,
                         const std::vector<ClipPlane>& planes)
    : dims_(dims) {
  for (int a = 0; a < 3; ++a) {
    spacing_[a] = spacing[a];
    // The first and last kept index; an estimate, then nudged so it agrees with crop_keeps exactly.
    const int n = dims[a];
    int lo = std::clamp(static_cast<int>(std::ceil(crop.min[a] * n - 0.5)), 0, n);
    while (lo > 0 && crop_keeps(lo - 1, n, crop.min[a], crop.max[a])) --lo;
    while (lo < n && !crop_keeps(lo, n, crop.min[a], crop.max[a])) ++lo;
    int hi = std::clamp(static_cast<int>(std::floor(crop.max[a] * n - 0.5)) + 1, lo, n);
    while (hi < n && crop_keeps(hi, n, crop.min[a], crop.max[a])) ++hi;
    while (hi > lo && !crop_keeps(hi - 1, n, crop.min[a], crop.max[a])) --hi;
    lo_[a] = lo;
    hi_[a] = hi;
  }
  for (const ClipPlane& p : planes) {
    const double len = length(p.normal);
    if (!(len > 0)) continue;  // the protocol refuses a zero normal; nothing to remove here
    planes_.push_back({{p.normal.x / len, p.normal.y / len, p.normal.z / len}, p.offset});
  }
  everything_ = planes_.empty() && lo_ == std::array<int, 3>{0, 0, 0} && hi_ == dims;
}

double VoxelRegion::side(const Plane& p, const int idx[3]) const {
  double s = 0;
  for (int a = 0; a < 3; ++a) s += p.n[a] * ((idx[a] - (dims_[a] - 1) * 0.5) * spacing_[a]);
  return s;
}

bool VoxelRegion::contains(int x, int y, int z) const {
  if (everything_) return true;
  const int idx[3] = {x, y, z};
  for (int a = 0; a < 3; ++a)
    if (idx[a] < lo_[a] || idx[a] >= hi_[a]) return false;
  for (const Plane& p : planes_)
    if (side(p, idx) > p.offset) return false;
  return true;
}

void VoxelRegion::line_range(int axis_k, int j, int k, int* i_begin, int* i_end) const {
  if (everything_) {  // every voxel of any line (a default region knows no dims)
    *i_begin = 0;
    *i_end = std::numeric_limits<int>::max();
    return;
  }
  const int ai = (axis_k + 1) % 3, aj = (axis_k + 2) % 3;
  if (j < lo_[aj] || j >= hi_[aj] || k < lo_[axis_k] || k >= hi_[axis_k]) {
    *i_begin = *i_end = 0;
    return;
  }
  int a = lo_[ai], b = hi_[ai];
  int idx[3];
  idx[aj] = j;
  idx[axis_k] = k;
  auto kept = [&](const Plane& p, int i) {
    idx[ai] = i;
    return side(p, idx) <= p.offset;
  };
  for (const Plane& p : planes_) {
    if (a >= b) break;
    // side() is monotone in i (a sum of one monotone term and constants, rounded
    // monotonically), so the kept voxels are a prefix or a suffix of [a, b).
    const double slope = p.n[ai] * spacing_[ai];  // change of side() per voxel along i
    if (slope == 0) {
      if (!kept(p, a)) b = a;
      continue;
    }
    // Estimate the crossing, then step until the exact test agrees on both sides of it.
    idx[ai] = 0;
    const double at0 = side(p, idx);
    const double cross = (p.offset - at0) / slope;  // i where side() = offset
    int c = static_cast<int>(std::clamp(std::floor(cross), double(a - 1), double(b)));
    if (slope > 0) {  // kept: i <= crossing
      c = std::min(c, b - 1);
      while (c + 1 < b && kept(p, c + 1)) ++c;
      while (c >= a && !kept(p, c)) --c;
      b = c + 1;
    } else {          // kept: i >= crossing
      c = std::min(std::max(c + 1, a), b);
      while (c > a && kept(p, c - 1)) --c;
      while (c < b && !kept(p, c)) ++c;
      a = c;
    }
  }
  *i_begin = a;
  *i_end = std::max(a, b);
}

std::string region_key(const CropBox& crop, const std::vector<ClipPlane>& planes) {
  std::string key;
  char buf[32];
  auto put = [&](double x) {
    std::snprintf(buf, sizeof buf, "%.17g,", x);
    key += buf;
  };
  for (int a = 0; a < 3; ++a) put(crop.min[a]);
  for (int a = 0; a < 3; ++a) put(crop.max[a]);
  for (const ClipPlane& p : planes) {
    key += "|";
    for (int a = 0; a < 3; ++a) put(p.normal[a]);
    put(p.offset);
  }
  return key;
}

bool VoxelRegion::operator==(const VoxelRegion& o) const {
  if (everything_ != o.everything_ || dims_ != o.dims_ || lo_ != o.lo_ || hi_ != o.hi_ ||
      planes_.size() != o.planes_.size())
    return false;
  for (int a = 0; a < 3; ++a)
    if (spacing_[a] != o.spacing_[a]) return false;
  for (size_t n = 0; n < planes_.size(); ++n)
    if (planes_[n].offset != o.planes_[n].offset || planes_[n].n[0] != o.planes_[n].n[0] ||
        planes_[n].n[1] != o.planes_[n].n[1] || planes_[n].n[2] != o.planes_[n].n[2])
      return false;
  return true;
}

}  // namespace sw
