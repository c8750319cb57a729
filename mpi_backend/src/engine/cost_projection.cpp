// cost_projection.cpp: slab projections placed in the global tables and summed over ranks.
#include "engine/cost_projection.h"

#include <algorithm>

namespace sw {

CostProjections gather_cost_projections(Communicator& comm, const HomeSlab& home, const std::vector<float>& alpha,
                                        float min_opacity, const VoxelRegion* region) {
  // Per class: transparent or not, as 0/1 bytes (one lookup per voxel, no float compare).
  std::vector<uint8_t> counts(alpha.size());
  for (size_t n = 0; n < alpha.size(); ++n) counts[n] = alpha[n] > min_opacity;
  const std::array<int, 3> dims = home.dims;
  const int nx = dims[0], ny = dims[1], nz = dims[2], z0 = home.range.z_begin;
  CostProjections c;
  c.dims = dims;
  c.along[0].assign(size_t(nz) * ny, 0);  // [z][y]: the slab's rows are its slices of the global table
  c.along[1].assign(size_t(nz) * nx, 0);  // [z][x]
  c.along[2].assign(size_t(ny) * nx, 0);  // [y][x]: the slab's sum is a partial of the global table
  std::vector<int32_t> row(nx);           // one x line's 0/1 costs
  int64_t total = 0;
  // One pass over the slab, the three projections together (the mask pass and the
  // projection pass it replaces took 5 ms for half of CThead at P = 2).
  for (int z = 0; z < home.range.size(); ++z) {
    int64_t* __restrict zx = c.along[1].data() + size_t(z + z0) * nx;
    for (int y = 0; y < ny; ++y) {
      const uint16_t* cls = home.classes.data() + (size_t(z) * ny + y) * nx;
      int64_t* __restrict yx = c.along[2].data() + size_t(y) * nx;
      int32_t* __restrict m = row.data();
      int32_t line = 0;
      int a = 0, b = nx;  // voxels the crop and clip keep: x lines are lines of principal axis z
      if (region && !region->everything()) region->line_range(2, y, z + z0, &a, &b);
      for (int x = 0; x < nx; ++x) line += (m[x] = x >= a && x < b ? counts[cls[x]] : 0);
      for (int x = 0; x < nx; ++x) {
        zx[x] += m[x];
        yx[x] += m[x];
      }
      c.along[0][size_t(z + z0) * ny + y] = line;
      total += line;
    }
  }
  for (auto& a : c.along) comm.allreduce(a.data(), static_cast<int>(a.size()), ReduceOp::sum);
  c.total = comm.allreduce(total, ReduceOp::sum);
  return c;
}

}  // namespace sw
