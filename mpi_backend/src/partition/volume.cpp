// volume.cpp: volume data partitioning (Amin et al.): object-space blocks along the cut axis, `over` compositing.
//
// Module p owns voxel lines [l_p, l_{p+1}) of every slice (equal widths, so
// equal voxel counts), unsheared. It computes the samples whose lower tap lies
// in its block: slice k's pixel u has taps u-io-1 and u-io, so module p computes
// the pixels with u - io - 1 in [l_p, l_{p+1}) and reads lines [l_p, l_{p+1}+1)
// (one voxel of halo above). The first non-empty block also takes lower tap -1
// (the pixel whose only voxel is line 0). Each (pixel, slice) sample is thus
// computed by exactly one module, and the partial images overlap near the cuts.
//
// Order: along a ray (fixed u) front to back, the lower tap u - io(k) - 1 moves
// monotonically, so every ray visits the blocks in the same order: increasing p
// when shear > 0 and the front is at high k, or shear < 0 and the front is at
// low k; decreasing p otherwise (no shear: rays never cross a cut, any order).
#include <algorithm>

#include "partition/methods.h"

namespace sw {

Partition partition_volume(const ViewFactorization& f, const PartitionOptions& o) {
  CutFrame fr = make_cut_frame(f, resolve_cut_axis(f, o));
  ColumnCost cost = column_cost_for(f, fr.axis, o.cost);
  const int P = o.ranks;
  Partition part = partition_header("volume", fr, Compositing::over, Grid{1, P});
  std::vector<int64_t> per_line(fr.n_cut, int64_t(fr.n_other) * fr.nk);  // voxels of each line across all slices
  std::vector<int> c = equal_cuts(per_line, P);
  int first = 0;  // first non-empty block
  while (first < P && c[first + 1] == c[first]) ++first;
  const int io_min = fr.nk ? *std::min_element(fr.io.begin(), fr.io.end()) : 0;
  const int io_max = fr.nk ? *std::max_element(fr.io.begin(), fr.io.end()) : 0;
  Range other{INT_MAX, INT_MIN};  // union of the slices' footprints across the cut axis
  for (int k = 0; k < fr.nk; ++k) {
    Range r = fr.other_footprint(k);
    other = Range{std::min(other.lo, r.lo), std::max(other.hi, r.hi)};
  }
  const bool increasing = fr.shear == 0 || (fr.shear > 0) == fr.front_is_high_k;
  for (int p = 0; p < P; ++p) {
    Module m;
    m.rank = p;
    m.col = p;
    m.slices = Range{0, fr.nk};
    Range block{c[p], c[p + 1]};
    Range need = block.empty() ? Range{} : intersect(Range{block.lo, block.hi + 1}, Range{0, fr.n_cut});
    m.needed.assign(fr.nk, need);
    m.owned.assign(fr.nk, block);
    m.voxel_count = int64_t(block.size()) * fr.n_other * fr.nk;
    for (int k = 0; k < fr.nk; ++k) m.nontransparent_count += cost.sum(k, block);
    m.empty = block.empty();
    if (!m.empty) {
      // Lower taps [lo, hi) -> pixels [lo + io + 1, hi + io + 1) in slice k; union over k.
      int tap_lo = block.lo - (p == first ? 1 : 0);
      Range cols = intersect(Range{tap_lo + io_min + 1, block.hi + io_max + 1}, Range{0, fr.extent});
      (fr.axis == CutAxis::u ? m.region_u : m.region_v) = cols;
      (fr.axis == CutAxis::u ? m.region_v : m.region_u) = other;
    }
    m.front_to_back_order = increasing ? p : P - 1 - p;
    part.modules.push_back(std::move(m));
  }
  assign_tiles(part);
  return part;
}

}  // namespace sw
