// cut_frame.h: a view seen along the cut axis, and the strip/slab modules every strip method builds.
//
// The methods only differ in where they cut; the footprint rules live here:
//   - slice k lands at integer offset io(k) = floor(offset(k)) along the cut axis;
//   - ownership: line l of slice k belongs to the strip holding column l + io(k);
//   - a strip [U0, U1) computes columns [U0, U1+1) (the warp reads floor(u)+1) and
//     reads lines [U0-io-1, U1+1-io) of slice k (bilinear taps u-io-1 and u-io).
#pragma once

#include <cstdint>
#include <vector>

#include "partition/column_cost.h"
#include "partition/partition.h"

namespace sw {

// CutFrame Definition: the factorization with the cut axis named "cut" and the other "other".
struct CutFrame {
  CutAxis axis = CutAxis::v;       // which intermediate axis is cut
  int n_cut = 0;                   // voxel lines along the cut axis per slice (ni for u, nj for v)
  int n_other = 0;                 // voxels per line (nj for u, ni for v)
  int nk = 0;                      // slices
  int extent = 0;                  // intermediate image size along the cut axis (pixels)
  int other_extent = 0;            // intermediate image size across the cut axis (pixels)
  double shear = 0;                // shear along the cut axis; tan(theta) = |shear|
  bool front_is_high_k = false;    // front-to-back order runs k downwards
  std::vector<int> io;             // floor(offset along the cut axis) of slice k
  std::vector<int> jo;             // floor(offset across the cut axis) of slice k

  // Column that owns line l of slice k: l + io(k), clamped into [0, extent) (floor(offset)
  // can be -1 by round-off at the slice whose offset is 0 in exact arithmetic).
  int column_of(int k, int l) const;
  // Lines of slice k owned by strip [U0, U1): [U0 - io, U1 - io) clipped to [0, n_cut)
  // (the first strip from line 0, the last to line n_cut, by the clamp).
  Range owned_lines(int k, Range strip) const;
  // Lines of slice k a strip reads: [U0 - io - 1, U1 + 1 - io) clipped; empty for an empty strip.
  Range needed_lines(int k, Range strip) const;
  // Pixels along the cut axis slice k touches: [io, io + n_cut + 1) clipped to [0, extent).
  Range footprint(int k) const;
  // Pixels across the cut axis slice k touches: [jo, jo + n_other + 1) clipped to [0, other_extent).
  Range other_footprint(int k) const;
};

CutFrame make_cut_frame(const ViewFactorization& f, CutAxis axis);

// Raw voxels per intermediate column (row) along the cut axis, slices in `slices`
// (ownership rule): count[u] = n_other * #{k : 0 <= u - io(k) < n_cut}.
std::vector<int64_t> column_voxels(const CutFrame& fr, Range slices);
// Cost per column with the same rule: cost[u] = sum_k c(k, u - io(k)).
std::vector<int64_t> column_costs(const CutFrame& fr, const ColumnCost& c, Range slices);

// Equal-weight cuts: boundaries b_0 = 0 <= b_1 <= ... <= b_parts = n of items
// [0, n) with weights w, each b_p the integer boundary whose prefix sum W(b) is
// nearest p/parts of the total (ties to the lower b). Inside a run of equal
// W(b) (zero weights) the boundary is chosen by the secondary weights the same
// way, when given; a run touching either end goes to that end, so zero-weight
// items at the ends join the neighbouring part. Every part weighs within one
// item of total/parts.
std::vector<int> equal_cuts(const std::vector<int64_t>& w, int parts, const std::vector<int64_t>* secondary = nullptr);
// The same with part p taking the fraction shares[p] of the total instead of 1/parts
// (shares: `parts` values > 0 summing to 1; nearest boundary in double arithmetic).
std::vector<int> share_cuts(const std::vector<int64_t>& w, const std::vector<double>& shares,
                            const std::vector<int64_t>* secondary = nullptr);

// The module of strip `strip` (cut-axis columns) restricted to the slab `slices`.
// Fills needed/owned per slice, the region it computes, counts and `empty`;
// rank, grid position, order and final ownership are left to the caller.
Module strip_module(const CutFrame& fr, const ColumnCost& cost, Range strip, Range slices);

// Final-pixel ranges [final_lo, final_hi) for strips given in increasing order,
// `active[s]` telling whether strip s has any work: the first active strip owns
// from INT_MIN, each active strip up to the next active strip's U0, the last
// to INT_MAX; inactive strips own nothing (their pixels are transparent).
std::vector<Range> final_ranges(const std::vector<Range>& strips, const std::vector<bool>& active);

// Equal-width tiles [floor(p W / P), floor((p+1) W / P)) of the intermediate image along the cut axis.
std::vector<int> equal_width_cuts(int extent, int parts);

// The shared header fields of a Partition for frame fr.
Partition partition_header(const std::string& method, const CutFrame& fr, Compositing c, Grid grid);

// The paper's case for tan(theta) against 2/P (relative tolerance 1e-9 for "equal").
PartitionCase classify_case(double tan_theta, int parts);

// Resolves the cut axis of the options for f.
CutAxis resolve_cut_axis(const ViewFactorization& f, const PartitionOptions& o);

}  // namespace sw
