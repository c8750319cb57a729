// crop_clip.h: the crop box and clip planes as the set of voxels that stay, line by line.
//
// Both act in the run-length encoding, not in the per-voxel classes: a voxel
// outside is left out of its line's runs (as a transparent one would be), so it
// costs the compositor nothing, the classes (and, distributed, the home slabs and
// the replica's three axis orders) stay as they are, and a crop or clip change
// costs one re-encoding instead of a reclassification. The kept voxels of a
// voxel line are one interval, since the crop box and every half-space are
// convex: line_range() gives it from a few comparisons per plane.
//
// Crop box: normalized data coordinates, voxel x kept when min <= (x + 0.5) / nx <= max
// (its centre inside), likewise y and z. Clip plane: the half-space
// normal . (p - centre) > offset is removed, p a voxel's physical position and
// centre the volume's ((dims - 1) / 2 voxels, view/view.h), normal made unit so
// that offset is a distance in physical units.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "geom/vec.h"

namespace sw {

struct CropBox {
  std::array<double, 3> min{0, 0, 0};     // normalized data coordinates, [0, 1] along x, y, z
  std::array<double, 3> max{1, 1, 1};     // >= min
  bool operator==(const CropBox& o) const { return min == o.min && max == o.max; }
};

struct ClipPlane {
  Vec3 normal{1, 0, 0};                   // the removed side; any non-zero length
  double offset = 0;                      // physical units from the volume's centre along the unit normal
};

// Exact text of a crop and clip (every number round-trips), for cache keys.
std::string region_key(const CropBox& crop, const std::vector<ClipPlane>& planes);

// VoxelRegion Definition: the voxels a crop box and clip planes leave, for one volume.
class VoxelRegion {
 public:
  VoxelRegion() = default;                // everything
  VoxelRegion(std::array<int, 3> dims, Vec3 spacing, const CropBox& crop, const std::vector<ClipPlane>& planes);

  bool everything() const { return everything_; }  // no voxel removed
  bool contains(int x, int y, int z) const;
  // Kept voxels [*i_begin, *i_end) of voxel line (j, k) of principal axis axis_k
  // (i = (k + 1) % 3, j = (k + 2) % 3 as in view/factorization.h); begin >= end when none.
  void line_range(int axis_k, int j, int k, int* i_begin, int* i_end) const;
  bool operator==(const VoxelRegion& o) const;
  // The crop box in voxels: [lo, hi) along x, y, z (the whole volume without a crop).
  const std::array<int, 3>& crop_lo() const { return lo_; }
  const std::array<int, 3>& crop_hi() const { return hi_; }

 private:
  struct Plane {
    double n[3];                          // unit normal
    double offset;                        // physical units
  };
  double side(const Plane& p, const int idx[3]) const;  // normal . (p - centre) of voxel idx
  bool everything_ = true;
  std::array<int, 3> dims_{0, 0, 0};      // voxels along x, y, z
  double spacing_[3] = {1, 1, 1};         // physical voxel size
  std::array<int, 3> lo_{0, 0, 0}, hi_{0, 0, 0};  // crop: voxels [lo, hi) kept along each axis
  std::vector<Plane> planes_;
};

}  // namespace sw
