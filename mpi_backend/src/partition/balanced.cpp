// balanced.cpp: work-balanced 1d / 2d (beyond the paper): cuts equalize the predicted render time.
//
// The paper equalizes raw voxel counts. What a module costs is (time_cost.h,
// calibrated on this machine) a fixed amount per (slice, scanline) it visits,
// an amount per run, and the samples it composites after early ray
// termination, which depend on what lies in front (view_work.h estimates them
// per line). These cuts minimize the largest predicted module time: the strips
// (and for 2d the slabs inside each strip, the front slab keeping early
// termination and the others not) on the per-column terms by the ownership
// rule. Without cost projections, or for a fully transparent volume, they fall
// back to the non-transparent count with the raw voxel count breaking ties: the
// paper's cuts. Unless the options fix it, the cut axis is the one with the
// faster predicted slowest module. On the time model, unless the options fix the
// grid, 2d-balanced also chooses its grid Pv x Ph: the one with the fastest
// predicted slowest module among those with no more slabs than the paper's grid
// for that axis (`2d`'s step 2), so its compositing never takes more `over`
// layers than the paper's; at a P with no divisor near sqrt(n) (P = 11 with
// n = 109 gives the paper 11 x 1, slice partitioning) that is 1 x P.
#include <algorithm>

#include "partition/methods.h"
#include "partition/paper_formulas.h"

namespace sw {

std::optional<StripTime> balanced_time(const ViewFactorization& f, const CutFrame& fr, const ColumnCost& cost,
                                       const PartitionOptions& o) {
  if (!o.time_model || !o.cost || o.cost->total == 0) return std::nullopt;
  return StripTime(fr, cost, o.work && o.work->fits(f) ? o.work : nullptr, calibrated_time_model(o.samples));
}

std::vector<int> balanced_strip_cuts(const CutFrame& fr, const ColumnCost& cost, int parts,
                                     const std::vector<double>& shares, const StripTime* time, int rows) {
  if (time) return time->strip_cuts(parts, shares, rows);
  // One strip is every column whatever the weights (equal_cuts and share_cuts give {0, extent}): a rank
  // rendering a batch's frame alone skips the per-column passes (column_costs was 1.5% of each rank at 8 clients).
  if (parts == 1) return {0, fr.extent};
  std::vector<int64_t> raw = column_voxels(fr, Range{0, fr.nk});
  if (int(shares.size()) == parts) return share_cuts(column_costs(fr, cost, Range{0, fr.nk}), shares, &raw);
  return equal_cuts(column_costs(fr, cost, Range{0, fr.nk}), parts, &raw);
}

std::vector<int> balanced_slab_cuts(const CutFrame& fr, const ColumnCost& cost, Range strip, int parts,
                                    const StripTime* time) {
  if (time) return time->slab_cuts(strip, parts);
  std::vector<int64_t> work(fr.nk), raw(fr.nk);  // per slice: non-transparent and raw voxels in the strip
  for (int k = 0; k < fr.nk; ++k) {
    Range own = fr.owned_lines(k, strip);
    work[k] = cost.sum(k, own);
    raw[k] = int64_t(own.size()) * fr.n_other;
  }
  return equal_cuts(work, parts, &raw);
}

double predicted_slowest_ns(const Partition& p, const ViewFactorization& f, const PartitionOptions& o) {
  const CutFrame fr = make_cut_frame(f, p.cut_axis);
  const std::shared_ptr<const ColumnCost> table = shared_column_cost_for(f, p.cut_axis, o.cost);
  const ColumnCost& cost = *table;
  const StripTime t(fr, cost, o.work && o.work->fits(f) ? o.work : nullptr, calibrated_time_model(o.samples));
  double slowest = 0;
  for (const Module& m : p.modules)
    slowest = std::max(slowest, t.ns(m.strip, m.slices, p.compositing == Compositing::merge || m.front_to_back_order == 0));
  return slowest;
}

namespace {

// Unless the caller fixes it, the cut axis is the one whose cuts predict the faster slowest module: cut u,
// every strip walks every scanline of every slice it touches; cut v, only its own scanlines.
template <class Build>
Partition on_faster_axis(const ViewFactorization& f, const PartitionOptions& o, Build build) {
  if (o.cut_axis || !o.cost || o.cost->total == 0) return build(o);
  PartitionOptions ou = o, ov = o;
  ou.cut_axis = CutAxis::u;
  ov.cut_axis = CutAxis::v;
  Partition pu = build(ou), pv = build(ov);
  return predicted_slowest_ns(pu, f, o) <= predicted_slowest_ns(pv, f, o) ? pu : pv;
}

}  // namespace

Partition partition_1d_balanced(const ViewFactorization& f, const PartitionOptions& o) {
  return on_faster_axis(f, o, [&](const PartitionOptions& x) { return build_1d(f, x, "1d-balanced", CutWeight::nontransparent); });
}

Partition partition_2d_balanced(const ViewFactorization& f, const PartitionOptions& o) {
  auto build = [&](const PartitionOptions& x) { return build_2d(f, x, "2d-balanced", CutWeight::nontransparent); };
  if (o.grid || !o.time_model || !o.cost || o.cost->total == 0) return on_faster_axis(f, o, build);
  // Grid and axis by the predicted slowest module: every axis (unless fixed) and every Pv x Ph = P with
  // Pv at most the paper's Pv on that axis; ties go to the paper's grid, then to the earlier candidate.
  std::optional<Partition> best;
  double best_ns = 0;
  for (CutAxis axis : {CutAxis::u, CutAxis::v}) {
    if (o.cut_axis && *o.cut_axis != axis) continue;
    PartitionOptions x = o;
    x.cut_axis = axis;
    const int paper_cols = paper::paper_ph(o.ranks, axis == CutAxis::u ? f.ni : f.nj);
    for (int cols = paper_cols; cols <= o.ranks; ++cols) {
      if (o.ranks % cols) continue;
      x.grid = Grid{o.ranks / cols, cols};
      Partition p = build(x);
      const double ns = predicted_slowest_ns(p, f, o) * (cols == paper_cols ? 1.0 : 1.0 + 1e-9);
      if (!best || ns < best_ns) {
        best_ns = ns;
        best = std::move(p);
      }
    }
  }
  return std::move(*best);
}

}  // namespace sw
