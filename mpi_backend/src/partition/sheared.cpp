// sheared.cpp: sheared volume data partitioning (Amin et al.): equal-width strips of the intermediate image.
//
// Strip p owns columns [floor(p W / P), floor((p+1) W / P)) of the W-wide
// intermediate image (along the cut axis) with every slice; strips are disjoint,
// their voxel counts are not equal (the end strips cut the sheared volume's
// triangles). Merge compositing.
#include "partition/methods.h"

namespace sw {

Partition partition_sheared(const ViewFactorization& f, const PartitionOptions& o) {
  CutFrame fr = make_cut_frame(f, resolve_cut_axis(f, o));
  ColumnCost cost = column_cost_for(f, fr.axis, o.cost);
  const int P = o.ranks;
  Partition part = partition_header("sheared", fr, Compositing::merge, Grid{1, P});
  std::vector<int> b = equal_width_cuts(fr.extent, P);
  add_merge_strips(part, fr, cost, b);
  return part;
}

}  // namespace sw
