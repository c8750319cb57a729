// slice.cpp: slice data partitioning (Sano et al.): contiguous slabs of slices, binary-swap compositing.
//
// Module p holds slices [k_p, k_{p+1}) with an equal number of voxels (every slice
// has n_cut * n_other), reads every line of them (no halo: slices are resampled
// independently), and writes a partial intermediate image covering the whole
// footprint of its slices, so the partial images overlap fully.
#include "partition/methods.h"

namespace sw {

Partition partition_slice(const ViewFactorization& f, const PartitionOptions& o) {
  CutFrame fr = make_cut_frame(f, resolve_cut_axis(f, o));
  ColumnCost cost = column_cost_for(f, fr.axis, o.cost);
  const int P = o.ranks;
  Partition part = partition_header("slice", fr, Compositing::binary_swap, Grid{P, 1});
  std::vector<int64_t> per_slice(fr.nk, int64_t(fr.n_cut) * fr.n_other);  // voxels of each slice
  std::vector<int> b = equal_cuts(per_slice, P);
  for (int p = 0; p < P; ++p) {
    Module m = strip_module(fr, cost, Range{0, fr.extent}, Range{b[p], b[p + 1]});
    m.rank = p;
    m.row = p;
    m.col = 0;
    // Slabs are in increasing k; the front one comes first in `over` order.
    m.front_to_back_order = fr.front_is_high_k ? P - 1 - p : p;
    part.modules.push_back(std::move(m));
  }
  assign_tiles(part);
  return part;
}

}  // namespace sw
