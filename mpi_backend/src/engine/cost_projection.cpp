// cost_projection.cpp: slab projections placed in the global tables and summed over ranks.
#include "engine/cost_projection.h"

#include <algorithm>

namespace sw {

CostProjections gather_cost_projections(Communicator& comm, const HomeSlab& home, const std::vector<float>& alpha,
                                        float min_opacity) {
  std::vector<uint8_t> mask(home.classes.size());
  for (size_t n = 0; n < mask.size(); ++n) mask[n] = alpha[home.classes[n]] > min_opacity;
  const std::array<int, 3> dims = home.dims;
  CostProjections local = cost_projections(mask, {dims[0], dims[1], home.range.size()});
  const int nx = dims[0], ny = dims[1], nz = dims[2], z0 = home.range.z_begin;
  CostProjections c;
  c.dims = dims;
  // Along x and y the slab's rows are its slices of the global [z][.] tables;
  // along z the slab's sum is already a partial of the global [y][x] table.
  c.along[0].assign(size_t(nz) * ny, 0);
  c.along[1].assign(size_t(nz) * nx, 0);
  c.along[2] = local.along[2];
  c.along[2].resize(size_t(ny) * nx, 0);
  for (int z = 0; z < home.range.size(); ++z) {
    std::copy_n(local.along[0].begin() + size_t(z) * ny, ny, c.along[0].begin() + size_t(z + z0) * ny);
    std::copy_n(local.along[1].begin() + size_t(z) * nx, nx, c.along[1].begin() + size_t(z + z0) * nx);
  }
  for (auto& a : c.along) comm.allreduce(a.data(), static_cast<int>(a.size()), ReduceOp::sum);
  c.total = comm.allreduce(local.total, ReduceOp::sum);
  return c;
}

}  // namespace sw
