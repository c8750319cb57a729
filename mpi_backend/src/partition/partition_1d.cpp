// partition_1d.cpp: the 1-D partitioning scheme (Lin-Yang-Chung sec. 3): strips of equal voxel count.
//
// Sheared, an n x n x n volume is a parallelogram in (u, k): each slice is n wide
// and slice k starts at k tan(theta). Cutting it "orthogonally" into P strips of
// n^2/P voxels per scanline gives three cases by tan(theta) against 2/P:
//   Case 1, tan > 2/P: triangles at the ends, Eq. (1) I_0 = n sqrt(2 tan / P);
//   Case 2, tan = 2/P: each triangle is one strip, Eq. (5) I_0 = n tan;
//   Case 3, tan < 2/P: trapezoids at the ends, Eq. (7) I_0 = n (1/P + tan/2).
// The cuts are placed here numerically on the exact integer column counts
// (every voxel counted once by the ownership rule), which is exact for any
// dims, spacing and shear; paper_formulas.h holds the closed forms (as printed
// and corrected: Eqs. (3) and (4) are wrong) that the tests check the cuts
// against.
#include "partition/methods.h"

namespace sw {

std::vector<int> strip_cuts(const CutFrame& fr, const ColumnCost& cost, int parts, CutWeight w,
                            const std::vector<double>& shares, const StripTime* time, int rows) {
  if (w == CutWeight::nontransparent) return balanced_strip_cuts(fr, cost, parts, shares, time, rows);
  // Column u holds n_other * #{k : 0 <= u - io(k) < n_cut} voxels; the n x n x n
  // closed form is n * (height of the parallelogram at u).
  return equal_cuts(column_voxels(fr, Range{0, fr.nk}), parts);
}

Partition build_1d(const ViewFactorization& f, const PartitionOptions& o, const char* name, CutWeight w) {
  CutFrame fr = make_cut_frame(f, resolve_cut_axis(f, o));
  const std::shared_ptr<const ColumnCost> table = shared_column_cost_for(f, fr.axis, o.cost);
  const ColumnCost& cost = *table;
  const int P = o.ranks;
  Partition part = partition_header(name, fr, Compositing::merge, Grid{1, P});
  // Algorithm 1D-partition step 2: M = 2/P against tan(theta).
  part.pcase = classify_case(part.tan_theta, P);
  const std::optional<StripTime> time =
      w == CutWeight::nontransparent ? balanced_time(f, fr, cost, o) : std::optional<StripTime>{};
  std::vector<int> b = strip_cuts(fr, cost, P, w, o.strip_shares, time ? &*time : nullptr);
  add_merge_strips(part, fr, cost, b);
  return part;
}

Partition partition_1d(const ViewFactorization& f, const PartitionOptions& o) {
  return build_1d(f, o, "1d", CutWeight::voxels);
}

}  // namespace sw
