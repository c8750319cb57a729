// balanced.cpp: work-balanced 1d / 2d (beyond the paper): cuts equalize non-transparent voxels.
//
// The paper equalizes raw voxel counts, but the renderer's run-length encoding
// skips transparent voxels, so a strip through empty space costs little and one
// through the object a lot. These cuts use the real per-column cost
//     cost[u] = sum_k c(k, u - io(k))       (ownership rule, c from column_cost.h)
// (and per-slice cost inside a strip for the 2d slabs), with the raw voxel
// count deciding among equally good boundaries (runs of empty columns), so a
// fully transparent volume falls back to the paper's cuts. The 2d grid is the
// same as for `2d`.
#include "partition/methods.h"

namespace sw {

std::vector<int> balanced_strip_cuts(const CutFrame& fr, const ColumnCost& cost, int parts,
                                     const std::vector<double>& shares) {
  std::vector<int64_t> raw = column_voxels(fr, Range{0, fr.nk});
  if (int(shares.size()) == parts) return share_cuts(column_costs(fr, cost, Range{0, fr.nk}), shares, &raw);
  return equal_cuts(column_costs(fr, cost, Range{0, fr.nk}), parts, &raw);
}

std::vector<int> balanced_slab_cuts(const CutFrame& fr, const ColumnCost& cost, Range strip, int parts) {
  std::vector<int64_t> work(fr.nk), raw(fr.nk);  // per slice: non-transparent and raw voxels in the strip
  for (int k = 0; k < fr.nk; ++k) {
    Range own = fr.owned_lines(k, strip);
    work[k] = cost.sum(k, own);
    raw[k] = int64_t(own.size()) * fr.n_other;
  }
  return equal_cuts(work, parts, &raw);
}

Partition partition_1d_balanced(const ViewFactorization& f, const PartitionOptions& o) {
  return build_1d(f, o, "1d-balanced", CutWeight::nontransparent);
}

Partition partition_2d_balanced(const ViewFactorization& f, const PartitionOptions& o) {
  return build_2d(f, o, "2d-balanced", CutWeight::nontransparent);
}

}  // namespace sw
