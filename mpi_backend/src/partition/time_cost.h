// time_cost.h: a module's render time predicted from its geometry and its view's work, and cuts that equalize it.
//
// What a module costs the renderer (render/slice_compositing.cpp), measured on
// this machine (docs/scaling.md, "The time model"):
//   T = per_module + per_slice * K + per_line * L + per_run * R + per_sample * S
//   K  slices walked: touched, with runs among the scanlines it reads (a
//      slice's set-up; the thinly filled slices at a volume's ends cost it
//      with hardly any L, R or S);
//   L  (slice, scanline) visits: every slice the module touches is walked
//      scanline by scanline, from its first to its last scanline with a run
//      (ViewWork j_lo, j_hi). Cut u (strips of columns): each touched slice
//      visits all those scanlines, whatever the strip's width; cut v (strips
//      of scanlines): the lines it reads (owned plus a halo line per side)
//      among them. Without a ViewWork: every scanline of a touched slice
//      (cut u), the owned lines plus the halo (cut v);
//   R  runs of non-transparent voxels its own encoding holds (ViewWork runs):
//      cut v, the runs of its scanlines; cut u, the runs starting in its lines
//      plus those crossing its first line from the left (ViewWork crossing_i:
//      a narrow strip holds a piece of every run through it);
//   S  samples composited: after early ray termination for a module whose rays
//      start at the view's front (ViewWork composited), every non-transparent
//      voxel for a slab behind another (its rays start fresh).
// Without a ViewWork, S is the non-transparent count and R is not known (0).
// Cuts minimize the largest predicted time (bisection on it, greedy parts),
// so a fixed cost that does not shrink with the width is paid for.
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "partition/column_cost.h"
#include "partition/cut_frame.h"
#include "partition/view_work.h"

namespace sw {

// TimeModel Definition: nanoseconds per unit of each term (thread CPU time).
struct TimeModel {
  double per_module = 0;  // a non-empty module's set-up
  double per_line = 0;    // per (slice, scanline) visit
  double per_slice = 0;   // per slice walked (one with a scanline of runs among the lines it reads)
  double per_run = 0;     // per run
  double per_sample = 0;  // per sample composited
};

// The constants fitted on this machine for frames of that voxel record (time_cost.cpp says by which command
// and how well).
TimeModel calibrated_time_model(SampleKind kind);

// TimeTerms Definition: a module's L, R, S (see above).
struct TimeTerms {
  double lines = 0, runs = 0, samples = 0;
  double slices = 0;  // slices walked: touched, with a scanline of runs among its lines (without a ViewWork: touched)
  bool empty = true;  // touches no slice
};

double predicted_ns(const TimeModel& m, const TimeTerms& t);

// Contiguous parts [b_p, b_p+1) of items [0, n) minimizing max_p cost(b_p, b_p+1) / (shares[p] * parts),
// b_0 = 0, b_parts = n; cost(a, b) is the part's cost, non-decreasing in b. Shares: > 0, any scale.
std::vector<int> minimax_cuts(int n, const std::vector<double>& shares, const std::function<double(int, int)>& cost);

// StripTime Definition: the predicted time of the strips and slabs of one view and cut axis.
class StripTime {
 public:
  // nontransparent: the view's non-transparent count table (column_cost_for); work: null, or its ViewWork
  // (used when it fits the factorization the frame was made from).
  StripTime(const CutFrame& fr, const ColumnCost& nontransparent, const ViewWork* work, const TimeModel& model);
  // The table is kept by reference: a temporary would dangle.
  StripTime(const CutFrame& fr, ColumnCost&& nontransparent, const ViewWork* work, const TimeModel& model) = delete;

  // Terms of strip `strip` over slices `slices`; front: its rays start at the view's front (early termination
  // estimate), else every non-transparent voxel is composited.
  TimeTerms terms(Range strip, Range slices, bool front) const;
  double ns(Range strip, Range slices, bool front) const { return predicted_ns(model_, terms(strip, slices, front)); }

  // Full-depth strips (1d-balanced; 2d-balanced with rows > 1 slabs per strip, whose back slabs lose early
  // termination: samples weighted 1/rows estimate, (rows - 1)/rows non-transparent).
  std::vector<int> strip_cuts(int parts, const std::vector<double>& shares, int rows = 1) const;
  // Slabs of contiguous slices inside strip `strip`, the front slab with the estimate, the others without.
  std::vector<int> slab_cuts(Range strip, int parts) const;

  const TimeModel& model() const { return model_; }

 private:
  // Full-depth terms of columns [U0, U1) from the per-column prefix sums.
  TimeTerms strip_terms(int u0, int u1, int rows) const;

  const CutFrame& fr_;
  TimeModel model_;
  const ColumnCost& nt_;           // non-transparent voxels per (slice, line)
  ColumnCost runs_, ert_;          // runs and estimated composited samples per (slice, line), from a ViewWork
  ColumnCost crossing_;            // cut u: runs crossing into line i from the left (empty: none)
  std::vector<double> cross_col_;  // per column u: sum over slices of crossing at line u - io(k) (a strip from u)
  double crossing_at(int k, int first_line) const;  // crossing_ of slice k at a strip's first owned line
  bool has_runs_ = false;          // runs_ and ert_ built (else: no runs, samples = nt_)
  std::vector<int> j_lo_, j_hi_;   // per slice: scanlines with a run (ViewWork j_lo, j_hi; empty: every scanline)
  int rows_of(int k, Range need, Range own) const;  // scanlines slice k walks for a module reading `need`, owning `own`
  std::vector<int> io_sorted_;     // fr.io sorted: slices a strip touches by two binary searches
  std::vector<double> pre_rows_;   // cut u with j_lo_: prefix over slices in io_sorted_ order of j_hi - j_lo
  std::vector<double> pre_active_; // cut v with j_lo_: prefix over columns c + 2 of #{k : io + j_lo <= c < io + j_hi}
  std::vector<double> pre_walked_; // cut u with j_lo_: prefix in io_sorted_ order of [j_lo < j_hi]
  std::vector<int> act_lo_, act_hi_;  // cut v with j_lo_: io + j_lo and io + j_hi of the slices with runs, sorted
  std::vector<double> pre_cells_, pre_runs_, pre_ert_, pre_nt_;  // per column u, prefix sums over [0, u)
};

}  // namespace sw
