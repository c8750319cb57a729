// cost_projection.cpp: slab projections placed in the global tables and summed over ranks.
#include "engine/cost_projection.h"

#include <algorithm>
#include <stdexcept>
#include <type_traits>
#include <variant>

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

namespace {

template <class Voxel>
CostProjections from_encoding(const RleVolume<Voxel>& r, std::array<int, 3> dims, uint16_t transparent_cls) {
  if (r.j_begin != 0 || r.j_end != r.nj || r.k_begin != 0 || r.k_end != r.nk || dims[r.axis_i] != r.ni ||
      dims[r.axis_j] != r.nj || dims[r.axis_k] != r.nk)
    throw std::invalid_argument("cost_projections_from_encoding: the encoding is not of the whole volume");
  CostProjections c;
  c.dims = dims;
  // along[a] is indexed by the other two axes, the lower one fastest (column_cost.h).
  auto strides = [&](int a, int axis_one, size_t* s_one, size_t* s_other) {
    const int fast = a == 0 ? 1 : 0;
    *s_one = axis_one == fast ? 1 : size_t(dims[fast]);
    *s_other = axis_one == fast ? size_t(dims[fast]) : 1;
  };
  size_t line_j, line_k, col_i, col_k;  // along[axis_i] at (j, k), along[axis_j] at (i, k)
  strides(r.axis_i, r.axis_j, &line_j, &line_k);
  strides(r.axis_j, r.axis_i, &col_i, &col_k);
  c.along[r.axis_i].assign(size_t(r.nj) * r.nk, 0);
  c.along[r.axis_j].assign(size_t(r.ni) * r.nk, 0);
  int64_t* lines = c.along[r.axis_i].data();
  int64_t* cols = c.along[r.axis_j].data();
  std::vector<int32_t> col(r.ni);  // slice k's counts per i
  for (int k = 0; k < r.nk; ++k) {
    std::fill(col.begin(), col.end(), 0);
    for (int j = 0; j < r.nj; ++j) {
      const size_t l = r.line_index(j, k);
      int64_t line = 0;
      for (uint32_t n = r.line_runs[l]; n < r.line_runs[l + 1]; ++n) {
        const Run& run = r.runs[n];
        const Voxel* v = r.voxels.data() + run.data;  // the run's voxels, from i = run.begin
        int32_t* at = col.data() + run.begin;
        for (int i = 0; i < run.end - run.begin; ++i) {
          const int32_t visible = v[i].cls != transparent_cls;
          at[i] += visible;
          line += visible;
        }
      }
      lines[j * line_j + k * line_k] = line;
      c.total += line;
    }
    for (int i = 0; i < r.ni; ++i) cols[i * col_i + k * col_k] = col[i];
  }
  return c;
}

}  // namespace

CostProjections cost_projections_from_encoding(const AnyRle& whole, std::array<int, 3> dims,
                                               uint16_t transparent_cls) {
  return std::visit([&](const auto& r) -> CostProjections {
    if constexpr (std::is_same_v<std::decay_t<decltype(r)>, std::monostate>)
      throw std::invalid_argument("cost_projections_from_encoding: no encoding");
    else return from_encoding(r, dims, transparent_cls);
  }, whole);
}

}  // namespace sw
