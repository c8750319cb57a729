// column_cost.h: per-(slice, voxel line) work, the input of the work-balanced cuts.
//
// The renderer's real work is the non-transparent voxels (the run-length
// encoding skips the rest). A view's cut geometry needs, for every slice k and
// every voxel line l along the cut axis, how many non-transparent voxels the
// line holds: an nk x n_cut table (ColumnCost). It is a projection of the
// volume's non-transparent mask along the third axis, so the three projections
// (CostProjections) serve every view; without them every voxel counts.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "partition/partition.h"

namespace sw {

// CostProjections Definition: the non-transparent mask summed along each object axis.
struct CostProjections {
  std::array<int, 3> dims{0, 0, 0};             // voxels along x, y, z
  std::array<std::vector<int64_t>, 3> along;    // along[a]: sum over axis a, indexed by the other two
                                                //   (lower axis fastest): along[0] = [z][y], along[1] = [z][x], along[2] = [y][x]
  int64_t total = 0;                            // non-transparent voxels in the volume
  uint64_t id = 0;                              // nonzero: names these counts (new_cost_projections_id()), and
                                                //   whoever changes them sets a new one or 0; 0: compared whole

  // Non-transparent voxels on the line (axis `line_axis` fixed at l) of slice k (axis `k_axis` fixed at k).
  int64_t line(int k_axis, int k, int line_axis, int l) const;
};

// A process-wide unique nonzero id for CostProjections::id.
uint64_t new_cost_projections_id();

// Builds the projections from a mask (x fastest, 1 = non-transparent).
CostProjections cost_projections(const std::vector<uint8_t>& nontransparent, std::array<int, 3> dims);

// ColumnCost Definition: nk x n_cut counts for one (k axis, cut line axis) pair.
struct ColumnCost {
  int nk = 0, n_cut = 0;          // slices, voxel lines per slice along the cut axis
  std::vector<int64_t> count;     // count[k * n_cut + l]: non-transparent voxels on line l of slice k
  std::vector<int64_t> prefix;    // prefix[k * (n_cut+1) + l]: sum of count over lines [0, l) of slice k

  int64_t at(int k, int l) const { return count[size_t(k) * n_cut + l]; }
  // Sum over the lines of `lines` (clipped to [0, n_cut)) in slice k.
  int64_t sum(int k, Range lines) const;
};

// A table from its counts (nk * n_cut values, count[k * n_cut + l]).
ColumnCost make_column_cost(int nk, int n_cut, std::vector<int64_t> count);

// Every voxel counts: count = n_other on every line.
ColumnCost uniform_column_cost(int nk, int n_cut, int n_other);

// The table of a view: k_axis and line_axis are object axes (0=x, 1=y, 2=z), different.
ColumnCost column_cost(const CostProjections& p, int k_axis, int line_axis);

// The table a partition with this factorization and cut axis uses (uniform without projections).
ColumnCost column_cost_for(const ViewFactorization& f, CutAxis axis, const CostProjections* p);
// The same table, kept by this thread for the next call that would build it again: the last few
// tables it made are reused while their inputs (axes, sizes and the projection's counts, compared
// whole) are the same. The pool's every frame cut on the same projections and built the same table
// (256 x 256 counts and prefixes: 1 MiB allocated and written, both ranks, every frame).
// Projections with a nonzero id match a table made from the same id without the comparison of
// their counts (CThead's 256 x 113 counts compared every frame were a third of the pool's plan
// stage at P = 2 once the column sums were cheap).
std::shared_ptr<const ColumnCost> shared_column_cost_for(const ViewFactorization& f, CutAxis axis,
                                                         const CostProjections* p);
// A table pushed out of the last few but still held by a caller (a shared_ptr it kept) is found again by
// the projections' id, without a build or a comparison.
// What this thread's shared_column_cost_for calls did so far: tables built, and tables found by
// comparing the projection's counts whole (no id, or another id for the same counts).
// Bytes a table or projections hold (their vectors' capacities): what a rank keeps to plan its cuts,
// counted in its resident bytes (cthead 256 x 256 x 113 at P = 2: 2.8-3.8 MiB per rank; the counts are int64).
size_t held_bytes(const ColumnCost& t);
size_t held_bytes(const CostProjections& p);

struct ColumnCostCacheStats {
  uint64_t built = 0;
  uint64_t compared = 0;
};
const ColumnCostCacheStats& column_cost_cache_stats();

}  // namespace sw
