// module_store.h: the classified voxels a rank keeps resident for its current module,
// and the exchange that rebuilds them when the partition changes.
//
// A module needs, per slice k of its slab, a range of voxel lines along the
// partition's cut axis (partition.h Module::needed, halo included); across
// the cut axis it needs whole lines. So the store is one rectangle
// [i0, i1) x [j0, j1) per slice, i fastest, one uint32 per voxel
// (class | normal << 16).
//
// Repartitioning moves only voxels whose holder changed: a voxel the rank
// needs comes from its own home slab, else from its previous module store,
// else from the home slab's owner. A slice whose stored rectangle still holds
// what the module needs there keeps it (next_layout): a small view step then
// rebuilds, moves and re-encodes only the slices whose lines left what they store,
// and a slice kept is neither walked nor copied (each slice has its own array). Every rank can derive every other rank's
// old and new layout (partitions are deterministic), so sender and receiver
// agree on the voxel order without sending coordinates: both walk the
// receiver's new layout slice by slice, line by line, voxel by voxel.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <utility>
#include <vector>

#include "distribution/home_slab.h"
#include "partition/partition.h"
#include "render/crop_clip.h"
#include "render/default_init_allocator.h"
#include "render/rle.h"

namespace sw {

struct SliceRect {
  int i0 = 0, i1 = 0, j0 = 0, j1 = 0;  // voxels [i0, i1) x [j0, j1) of one slice
  size_t voxels() const { return (i1 > i0 && j1 > j0) ? size_t(i1 - i0) * (j1 - j0) : 0; }
};

// StoreLayout Definition: which voxels a rank stores for one partition.
struct StoreLayout {
  int axis_k = 2, axis_i = 0, axis_j = 1;  // object axes of k, i, j
  int k_begin = 0, k_end = 0;              // slices stored
  std::vector<SliceRect> rects;            // per slice k in [k_begin, k_end)

  size_t voxels() const;
  // True when voxel (x, y, z) is stored.
  bool contains(int x, int y, int z) const;
  bool operator==(const StoreLayout& o) const;
  bool operator!=(const StoreLayout& o) const { return !(*this == o); }
};

// The layout a module needs (empty modules store nothing), widened by
// `margin` voxel lines on both sides along the cut axis so that small view
// changes stay inside what is stored and move nothing. With `crop`, only the
// voxels inside its crop box (render/crop_clip.h): the others are never rendered,
// so they are neither stored nor moved.
StoreLayout layout_of(const Module& m, const Partition& p, const ViewFactorization& f, int margin = 0,
                      const VoxelRegion* crop = nullptr);
// True when `stored` holds every voxel of `needed`.
bool covers(const StoreLayout& stored, const StoreLayout& needed);
// The layout to store next for module m, given what is stored (`stored`): per slice, the
// stored rectangle when it holds the slice's needs (layout_of without margin) and is at
// most `margin` lines wider along the cut axis than the slice's widened rectangle (so the
// stored share stays bounded), else the widened rectangle (layout_of with `margin`).
// Equals `stored` when stored covers the module (nothing moves), layout_of(margin) after
// an axis change.
StoreLayout next_layout(const StoreLayout& stored, const Module& m, const Partition& p, const ViewFactorization& f,
                        int margin, const VoxelRegion* crop = nullptr);

// `next` grown by what `stored` holds: per slice, the smallest rectangle holding both (same axes; else
// `next`). A store laid out so keeps every line it held and only gains the ones `next` adds, so the
// views an orbit returns to are covered and move nothing; what bounds it is the memory budget
// (exchange_modules' StoreBudget), not the margin. Holds `next`, hence the module's needs.
StoreLayout grown_layout(const StoreLayout& stored, const StoreLayout& next);

// Slice k's rectangle in `l` (empty outside its slices).
SliceRect rect_at(const StoreLayout& l, int k);
// True when a and b store the same voxels of a slice (two empty rectangles are the same).
bool same_rect(const SliceRect& a, const SliceRect& b);
// `after`'s rectangles for the slices below k_end and `before`'s from k_end on (`before`'s only when it
// has after's axes): a layout reached a part at a time, a range of slices per exchange, each exchange
// moving only the part's slices (Engine::place_modules_ahead: the modules of the axis a view turns to,
// ahead of the turn). Slices at either end that store nothing are left out.
StoreLayout splice_layout(const StoreLayout& before, const StoreLayout& after, int k_end);

// A store's slice arrays are written whole by the exchange right after they are sized, and
// zero-filling 15-24 MiB first (an axis switch at P = 2) was a pass over all of it for nothing.
using StoreSlice = std::vector<uint32_t, DefaultInitAllocator<uint32_t>>;

// ModuleStore Definition
struct ModuleStore {
  StoreLayout layout;                          // what is stored
  std::vector<StoreSlice> slices;              // per slice k - k_begin: class | normal << 16, j rows, i fastest
  // Per slice, per row j: the class min | max << 16 of each kSegment voxels (rle.h
  // LineData::segments), global segments i0 >> kSegmentShift .. (i1 - 1) >> kSegmentShift
  // of the stored voxels only. The encoder skips a segment with no visible class without
  // reading it: an axis switch's module encoding read every stored voxel (3-4 M at P = 2
  // on CThead 256, 6-8 ms) where a few percent are visible.
  std::vector<std::vector<uint32_t>> segments;

  size_t bytes() const;
  // Voxel (i, j) of slice k, which must be stored.
  uint32_t at(int k, int j, int i) const {
    const SliceRect& r = layout.rects[k - layout.k_begin];
    return slices[k - layout.k_begin][size_t(j - r.j0) * (r.i1 - r.i0) + (i - r.i0)];
  }
  // RLE line source over this store (render/rle.h), with the segment summaries.
  LineSource line_source() const;
};

// Segments per row of rectangle r (ModuleStore::segments).
inline int segments_per_row(const SliceRect& r) {
  return r.i1 > r.i0 ? ((r.i1 - 1) >> kSegmentShift) - (r.i0 >> kSegmentShift) + 1 : 0;
}
// The segment summaries of one slice's voxels `v` (rectangle r) into `out`.
void summarize_slice(const SliceRect& r, const uint32_t* v, std::vector<uint32_t>* out);

inline uint32_t pack_voxel(uint16_t cls, uint16_t normal) { return uint32_t(cls) | (uint32_t(normal) << 16); }

// Sender side: the voxels of `home` that rank d needs under `new_d` and did
// not already hold under `old_d`, in new_d's walk order (slices whose rectangle
// is unchanged are skipped: they need nothing).
void pack_for_rank(const HomeSlab& home, const StoreLayout& new_d, const StoreLayout& old_d, std::vector<uint32_t>* out);
// The same stream appended to `out` (the exchange packs every destination into one buffer).
void append_for_rank(const HomeSlab& home, const StoreLayout& new_d, const StoreLayout& old_d, std::vector<uint32_t>* out);
// The same into a buffer whose growth is not zero-filled (the exchange's send buffer).
void append_for_rank(const HomeSlab& home, const StoreLayout& new_d, const StoreLayout& old_d, StoreSlice* out);

// One sender's stream as received: `voxels` records at `bytes` (any alignment: read with memcpy).
struct VoxelStream {
  const uint8_t* bytes = nullptr;
  size_t voxels = 0;
};

// Receiver side: `store` becomes `layout`'s, from the home slab, its previous
// slices and the streams received from each rank (indexed by sender). A slice
// whose rectangle is unchanged keeps its array (no copy).
void update_store(ModuleStore& store, const StoreLayout& layout, const HomeSlab& home, int ranks,
                  const std::vector<std::vector<uint32_t>>& received);
// The same, reading each sender's stream in place (the exchange's receive buffer: no copy out of it).
void update_store(ModuleStore& store, const StoreLayout& layout, const HomeSlab& home, int ranks,
                  const std::vector<VoxelStream>& received);

}  // namespace sw
