// partition_2d.cpp: the 2-D partitioning scheme (Lin-Yang-Chung sec. 4): Ph strips x Pv slabs.
//
// The 1-D scheme cuts the sheared volume into Ph strips (columns of the grid);
// each strip is cut into Pv slabs of contiguous slices with equal voxel counts
// (rows of the grid), so module (i, j) is slab i of strip j. Inside a strip the
// slabs' partial intermediate images overlap and are composited with `over`
// front to back; the strips are then merged.
//
// Grid: unless the caller fixes Pv x Ph, algorithm step 2 factorizes P = Pv * Ph
// with Ph the largest divisor of P not above sqrt(n), n the number of voxel
// lines along the cut axis (paper_ph in paper_formulas.h).
//
// Ranks are row major: rank = i * Ph + j. A slab's front_to_back_order is its
// position inside its column, front first; the column's final pixels are held
// by row Pv - 1 (the paper's P_{Pv-1, j}), or by the last row with work when
// that slab is empty (empty modules cost nothing).
//
// The paper warps each slab and composites the warped images; warping does not
// commute with `over` (bilinear weights inside a non-linear blend), so to match
// the serial renderer the column composites its intermediate images first and
// warps once; the module's final range says which final pixels that warp owns.
#include <stdexcept>
#include <string>

#include "partition/methods.h"
#include "partition/paper_formulas.h"

namespace sw {

std::vector<int> slab_cuts(const CutFrame& fr, const ColumnCost& cost, Range strip, int parts, CutWeight w,
                           const StripTime* time) {
  if (w == CutWeight::nontransparent) return balanced_slab_cuts(fr, cost, strip, parts, time);
  std::vector<int64_t> per_slice(fr.nk);  // voxels of the strip in slice k
  for (int k = 0; k < fr.nk; ++k) per_slice[k] = int64_t(fr.owned_lines(k, strip).size()) * fr.n_other;
  return equal_cuts(per_slice, parts);
}

Partition build_2d(const ViewFactorization& f, const PartitionOptions& o, const char* name, CutWeight w) {
  CutFrame fr = make_cut_frame(f, resolve_cut_axis(f, o));
  const std::shared_ptr<const ColumnCost> table = shared_column_cost_for(f, fr.axis, o.cost);
  const ColumnCost& cost = *table;
  const int P = o.ranks;
  Grid g;
  if (o.grid) {
    g = *o.grid;
    if (g.rows < 1 || g.cols < 1 || g.rows * g.cols != P)
      throw std::invalid_argument("grid " + std::to_string(g.rows) + "x" + std::to_string(g.cols) +
                                  " does not multiply to " + std::to_string(P) + " ranks");
  } else {
    g.cols = paper::paper_ph(P, fr.n_cut);
    g.rows = P / g.cols;
  }
  Partition part = partition_header(name, fr, Compositing::over_then_merge, g);
  // Algorithm 2D-partition step 3: M = 2/Ph against tan(theta).
  part.pcase = classify_case(part.tan_theta, g.cols);
  part.modules.resize(P);
  const std::optional<StripTime> time =
      w == CutWeight::nontransparent ? balanced_time(f, fr, cost, o) : std::optional<StripTime>{};
  const StripTime* t = time ? &*time : nullptr;
  std::vector<int> b = strip_cuts(fr, cost, g.cols, w, {}, t, g.rows);
  std::vector<Range> strips(g.cols);
  std::vector<bool> active(g.cols, false);  // column has a slab with work
  for (int j = 0; j < g.cols; ++j) {
    strips[j] = Range{b[j], b[j + 1]};
    std::vector<int> s = slab_cuts(fr, cost, strips[j], g.rows, w, t);
    for (int i = 0; i < g.rows; ++i) {
      Module m = strip_module(fr, cost, strips[j], Range{s[i], s[i + 1]});
      m.rank = i * g.cols + j;
      m.row = i;
      m.col = j;
      m.front_to_back_order = fr.front_is_high_k ? g.rows - 1 - i : i;
      active[j] = active[j] || !m.empty;
      part.modules[m.rank] = std::move(m);
    }
  }
  std::vector<Range> fin = final_ranges(strips, active);
  std::vector<int> root(g.cols, g.rows - 1);  // row holding the column's final pixels
  for (int j = 0; j < g.cols; ++j)
    while (root[j] > 0 && part.modules[root[j] * g.cols + j].empty) --root[j];
  for (Module& m : part.modules) {
    m.final_lo = fin[m.col].lo;
    m.final_hi = fin[m.col].hi;
    m.owns_final = m.row == root[m.col] && fin[m.col].hi > fin[m.col].lo;
  }
  return part;
}

Partition partition_2d(const ViewFactorization& f, const PartitionOptions& o) {
  return build_2d(f, o, "2d", CutWeight::voxels);
}

}  // namespace sw
