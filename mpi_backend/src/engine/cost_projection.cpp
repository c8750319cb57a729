// cost_projection.cpp: slab projections placed in the global tables and summed over ranks.
#include "engine/cost_projection.h"

#include <algorithm>
#include <stdexcept>
#include <string>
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

// Slices [k0, k1) of `r` into c, whose along[axis_i] and along[axis_j] are sized already.
template <class Voxel>
void add_slices(const RleVolume<Voxel>& r, std::array<int, 3> dims, uint16_t transparent_cls, int k0, int k1,
                CostProjections& c) {
  // along[a] is indexed by the other two axes, the lower one fastest (column_cost.h).
  auto strides = [&](int a, int axis_one, size_t* s_one, size_t* s_other) {
    const int fast = a == 0 ? 1 : 0;
    *s_one = axis_one == fast ? 1 : size_t(dims[fast]);
    *s_other = axis_one == fast ? size_t(dims[fast]) : 1;
  };
  size_t line_j, line_k, col_i, col_k;  // along[axis_i] at (j, k), along[axis_j] at (i, k)
  strides(r.axis_i, r.axis_j, &line_j, &line_k);
  strides(r.axis_j, r.axis_i, &col_i, &col_k);
  int64_t* lines = c.along[r.axis_i].data();
  int64_t* cols = c.along[r.axis_j].data();
  std::vector<int32_t> col(r.ni);  // slice k's counts per i
  for (int k = k0; k < k1; ++k) {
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
}

template <class Voxel>
void check_lines(const RleVolume<Voxel>& r, std::array<int, 3> dims, const char* what) {
  if (r.j_begin != 0 || r.j_end != r.nj || dims[r.axis_i] != r.ni || dims[r.axis_j] != r.nj || dims[r.axis_k] != r.nk)
    throw std::invalid_argument(std::string(what) + ": the encoding is not of every line of the volume");
}

template <class Voxel>
CostProjections from_encoding(const RleVolume<Voxel>& r, std::array<int, 3> dims, uint16_t transparent_cls) {
  check_lines(r, dims, "cost_projections_from_encoding");
  if (r.k_begin != 0 || r.k_end != r.nk)
    throw std::invalid_argument("cost_projections_from_encoding: the encoding is not of the whole volume");
  CostProjections c;
  c.dims = dims;
  c.along[r.axis_i].assign(size_t(r.nj) * r.nk, 0);
  c.along[r.axis_j].assign(size_t(r.ni) * r.nk, 0);
  add_slices(r, dims, transparent_cls, 0, r.nk, c);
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

namespace {
template <class Voxel>
void add_slices_checked(const RleVolume<Voxel>& r, std::array<int, 3> dims, uint16_t transparent_cls, int k_begin,
                        int k_end, CostProjections* c) {
  check_lines(r, dims, "add_cost_projection_slices");
  if (k_begin < r.k_begin || k_end > r.k_end || k_begin > k_end)
    throw std::invalid_argument("add_cost_projection_slices: slices outside the encoding");
  if (c->along[r.axis_i].size() != size_t(r.nj) * r.nk || c->along[r.axis_j].size() != size_t(r.ni) * r.nk) {
    for (auto& a : c->along) a.clear();
    c->total = 0;
    c->dims = dims;
    c->along[r.axis_i].assign(size_t(r.nj) * r.nk, 0);
    c->along[r.axis_j].assign(size_t(r.ni) * r.nk, 0);
  }
  add_slices(r, dims, transparent_cls, k_begin, k_end, *c);
}
}  // namespace

void add_cost_projection_slices(const AnyRle& encoding, std::array<int, 3> dims, uint16_t transparent_cls,
                                int k_begin, int k_end, CostProjections* c) {
  c->id = 0;  // the counts change: no longer the ones an id named
  if (const auto* u = std::get_if<RleVolume<VoxelUnshaded>>(&encoding))
    add_slices_checked(*u, dims, transparent_cls, k_begin, k_end, c);
  else if (const auto* s = std::get_if<RleVolume<VoxelShaded>>(&encoding))
    add_slices_checked(*s, dims, transparent_cls, k_begin, k_end, c);
  else
    throw std::invalid_argument("add_cost_projection_slices: no encoding");
}

}  // namespace sw
