// module_store.cpp: module layouts, the exchange's packing and assembly.
#include "distribution/module_store.h"

#include <algorithm>
#include <climits>
#include <cstring>
#include <stdexcept>

namespace sw {

size_t StoreLayout::voxels() const {
  size_t n = 0;
  for (const SliceRect& r : rects) n += r.voxels();
  return n;
}

bool StoreLayout::contains(int x, int y, int z) const {
  const int p[3] = {x, y, z};
  const int k = p[axis_k];
  if (k < k_begin || k >= k_end) return false;
  const SliceRect& r = rects[k - k_begin];
  const int i = p[axis_i], j = p[axis_j];
  return i >= r.i0 && i < r.i1 && j >= r.j0 && j < r.j1;
}

bool StoreLayout::operator==(const StoreLayout& o) const {
  if (voxels() == 0 && o.voxels() == 0) return true;
  if (axis_k != o.axis_k || k_begin != o.k_begin || k_end != o.k_end || rects.size() != o.rects.size()) return false;
  for (size_t n = 0; n < rects.size(); ++n) {
    const SliceRect &a = rects[n], &b = o.rects[n];
    if (a.voxels() == 0 && b.voxels() == 0) continue;
    if (a.i0 != b.i0 || a.i1 != b.i1 || a.j0 != b.j0 || a.j1 != b.j1) return false;
  }
  return true;
}

bool covers(const StoreLayout& stored, const StoreLayout& needed) {
  if (needed.voxels() == 0) return true;
  if (stored.axis_k != needed.axis_k) return false;
  for (int k = needed.k_begin; k < needed.k_end; ++k) {
    const SliceRect& n = needed.rects[k - needed.k_begin];
    if (n.voxels() == 0) continue;
    if (k < stored.k_begin || k >= stored.k_end) return false;
    const SliceRect& s = stored.rects[k - stored.k_begin];
    if (n.i0 < s.i0 || n.i1 > s.i1 || n.j0 < s.j0 || n.j1 > s.j1) return false;
  }
  return true;
}

StoreLayout layout_of(const Module& m, const Partition& p, const ViewFactorization& f, int margin,
                      const VoxelRegion* crop) {
  StoreLayout l;
  l.axis_k = f.axis_k;
  l.axis_i = f.axis_i;
  l.axis_j = f.axis_j;
  if (m.empty) return l;
  // With a margin, slice k also stores what its neighbours within `reach` slices need:
  // as the view turns, a strip's band slides across the slices, so a slice that needs
  // nothing now (or a slice just outside the module) needs its neighbour's lines next.
  // Measured without it: a 1-degree orbit about an x-principal view repartitioned on
  // every frame.
  const int reach = margin > 0 ? std::max(1, margin / 4) : 0;  // slices
  l.k_begin = std::max(0, m.slices.lo - reach);
  l.k_end = std::min(f.nk, m.slices.hi + reach);
  for (int k = l.k_begin; k < l.k_end; ++k) {
    Range need;  // voxel lines along the cut axis, over the neighbourhood
    for (int q = std::max(l.k_begin, k - reach); q < std::min(l.k_end, k + reach + 1); ++q) {
      const Range n = m.needed_at(q);
      if (n.empty()) continue;
      need = need.empty() ? n : Range{std::min(need.lo, n.lo), std::max(need.hi, n.hi)};
    }
    SliceRect r;
    if (need.empty()) {
      l.rects.push_back(r);
      continue;
    }
    if (p.cut_axis == CutAxis::v) r = {0, f.ni, std::max(0, need.lo - margin), std::min(f.nj, need.hi + margin)};
    else r = {std::max(0, need.lo - margin), std::min(f.ni, need.hi + margin), 0, f.nj};
    if (crop) {  // the crop box's part of the rectangle (an empty one outside its slices)
      const bool inside = k >= crop->crop_lo()[f.axis_k] && k < crop->crop_hi()[f.axis_k];
      r.i0 = std::max(r.i0, crop->crop_lo()[f.axis_i]);
      r.i1 = inside ? std::min(r.i1, crop->crop_hi()[f.axis_i]) : r.i0;
      r.j0 = std::max(r.j0, crop->crop_lo()[f.axis_j]);
      r.j1 = inside ? std::min(r.j1, crop->crop_hi()[f.axis_j]) : r.j0;
      if (r.i1 <= r.i0 || r.j1 <= r.j0) r = SliceRect{};
    }
    l.rects.push_back(r);
  }
  return l;
}

StoreLayout next_layout(const StoreLayout& stored, const Module& m, const Partition& p, const ViewFactorization& f,
                        int margin, const VoxelRegion* crop) {
  StoreLayout wide = layout_of(m, p, f, margin, crop);
  if (stored.axis_k != wide.axis_k || stored.axis_i != wide.axis_i || stored.voxels() == 0 || m.empty) return wide;
  const StoreLayout need = layout_of(m, p, f, 0, crop);
  const bool cut_v = p.cut_axis == CutAxis::v;
  auto extent = [cut_v](const SliceRect& r) { return cut_v ? r.j1 - r.j0 : r.i1 - r.i0; };
  for (int k = wide.k_begin; k < wide.k_end; ++k) {
    if (k < stored.k_begin || k >= stored.k_end) continue;
    const SliceRect& s = stored.rects[k - stored.k_begin];
    SliceRect& w = wide.rects[k - wide.k_begin];
    if (s.voxels() == 0) continue;
    if (extent(s) > extent(w) + margin) continue;  // bounded: a kept rectangle never grows past this
    const bool in_need = k >= need.k_begin && k < need.k_end;
    const SliceRect n = in_need ? need.rects[k - need.k_begin] : SliceRect{};
    if (n.voxels() == 0 || (n.i0 >= s.i0 && n.i1 <= s.i1 && n.j0 >= s.j0 && n.j1 <= s.j1)) w = s;
  }
  return wide;
}

StoreLayout grown_layout(const StoreLayout& stored, const StoreLayout& next) {
  if (stored.voxels() == 0 || stored.axis_k != next.axis_k || stored.axis_i != next.axis_i) return next;
  if (next.voxels() == 0) return stored;
  StoreLayout g;
  g.axis_k = next.axis_k, g.axis_i = next.axis_i, g.axis_j = next.axis_j;
  g.k_begin = std::min(stored.k_begin, next.k_begin);
  g.k_end = std::max(stored.k_end, next.k_end);
  g.rects.resize(size_t(g.k_end - g.k_begin));
  for (int k = g.k_begin; k < g.k_end; ++k) {
    const SliceRect s = rect_at(stored, k), n = rect_at(next, k);
    SliceRect& r = g.rects[k - g.k_begin];
    if (s.voxels() == 0) r = n;
    else if (n.voxels() == 0) r = s;
    else r = {std::min(s.i0, n.i0), std::max(s.i1, n.i1), std::min(s.j0, n.j0), std::max(s.j1, n.j1)};
  }
  return g;
}

SliceRect rect_at(const StoreLayout& l, int k) {
  return k >= l.k_begin && k < l.k_end ? l.rects[k - l.k_begin] : SliceRect{};
}

bool same_rect(const SliceRect& a, const SliceRect& b) {
  if (a.voxels() == 0 || b.voxels() == 0) return a.voxels() == b.voxels();
  return a.i0 == b.i0 && a.i1 == b.i1 && a.j0 == b.j0 && a.j1 == b.j1;
}

StoreLayout splice_layout(const StoreLayout& before, const StoreLayout& after, int k_end) {
  const bool same_axes = before.axis_k == after.axis_k && before.axis_i == after.axis_i;
  StoreLayout s;
  s.axis_k = after.axis_k, s.axis_i = after.axis_i, s.axis_j = after.axis_j;
  auto rect = [&](int k) { return k < k_end ? rect_at(after, k) : same_axes ? rect_at(before, k) : SliceRect{}; };
  int lo = std::min(after.k_begin, same_axes ? before.k_begin : after.k_begin);
  int hi = std::max(after.k_end, same_axes ? before.k_end : after.k_end);
  while (lo < hi && rect(lo).voxels() == 0) ++lo;
  while (hi > lo && rect(hi - 1).voxels() == 0) --hi;
  if (lo >= hi) return s;  // nothing stored: k_begin = k_end = 0
  s.k_begin = lo, s.k_end = hi;
  s.rects.resize(size_t(hi - lo));
  for (int k = lo; k < hi; ++k) s.rects[k - lo] = rect(k);
  return s;
}

LineSource ModuleStore::line_source() const {
  return [this](int j, int k) {
    LineData d;
    if (k < layout.k_begin || k >= layout.k_end) return d;
    const SliceRect& r = layout.rects[k - layout.k_begin];
    if (j < r.j0 || j >= r.j1 || r.i1 <= r.i0) return d;
    // uint32 voxel = two uint16 (class, normal) on a little-endian host: stride 2.
    const uint16_t* row = reinterpret_cast<const uint16_t*>(slices[k - layout.k_begin].data() +
                                                            size_t(j - r.j0) * (r.i1 - r.i0));
    d.cls = row - 2 * ptrdiff_t(r.i0);
    d.nrm = d.cls + 1;
    d.stride = 2;
    d.i_begin = r.i0;
    d.i_end = r.i1;
    const std::vector<uint32_t>& segs = segments[k - layout.k_begin];
    const int per_row = segments_per_row(r);
    if (segs.size() == size_t(per_row) * (r.j1 - r.j0))  // virtual origin: segment 0 of the line
      d.segments = segs.data() + size_t(j - r.j0) * per_row - (r.i0 >> kSegmentShift);
    return d;
  };
}

void summarize_slice(const SliceRect& r, const uint32_t* v, std::vector<uint32_t>* out) {
  const int per_row = segments_per_row(r), rows = r.j1 > r.j0 ? r.j1 - r.j0 : 0, w = r.i1 - r.i0;
  out->resize(size_t(per_row) * rows);
  const int s0 = r.i0 >> kSegmentShift;
  for (int j = 0; j < rows; ++j) {
    const uint32_t* line = v + size_t(j) * w;  // voxel r.i0 of the row
    uint32_t* seg = out->data() + size_t(j) * per_row;
    for (int s = 0; s < per_row; ++s) {
      const int a = std::max(r.i0, (s0 + s) << kSegmentShift), b = std::min(r.i1, (s0 + s + 1) << kSegmentShift);
      uint32_t lo = 0xffff, hi = 0;
      for (int i = a; i < b; ++i) {
        const uint32_t c = line[i - r.i0] & 0xffff;
        lo = std::min(lo, c);
        hi = std::max(hi, c);
      }
      seg[s] = lo | (hi << 16);
    }
  }
}

size_t ModuleStore::bytes() const {
  size_t n = 0;
  for (const auto& v : slices) n += v.capacity();  // held, not only used (arrays are reused)
  for (const auto& v : segments) n += v.capacity();
  return n * sizeof(uint32_t);
}

namespace {

// Where a piece of a receiver's line comes from.
enum class Source { home, previous, remote };

// Splits every line of `layout` (walk order: slice k ascending, then j, then
// i) into pieces [i_begin, i_end) of one source: the receiver's home slab,
// its previous store, or the home slab of rank `owner`. Pieces are found by
// range arithmetic, so an exchange costs a few operations per line plus a
// copy per voxel. A previous store sliced along another principal axis is
// not reused: after an axis change nearly every voxel changes hands anyway,
// and testing it voxel by voxel cost more than fetching from the slabs.
// A slice stored before with the same rectangle is not split: `kept(k)` is called
// instead (all of it is in the previous store: nothing to send or copy).
template <class Piece, class Kept>
void for_each_piece(const StoreLayout& layout, const StoreLayout& previous, SlabRange home, int nz, int ranks,
                    Piece piece, Kept kept) {
  const bool z_along_line = layout.axis_i == 2;  // z varies along each line
  const bool same_axes = previous.axis_k == layout.axis_k && previous.axis_i == layout.axis_i;
  int p[3];
  for (int k = layout.k_begin; k < layout.k_end; ++k) {
    const SliceRect& r = layout.rects[k - layout.k_begin];
    p[layout.axis_k] = k;
    const bool prev_slice = same_axes && k >= previous.k_begin && k < previous.k_end;
    const SliceRect* pr = prev_slice ? &previous.rects[k - previous.k_begin] : nullptr;
    if (pr && same_rect(*pr, r)) {
      kept(k);
      continue;
    }
    for (int j = r.j0; j < r.j1; ++j) {
      p[layout.axis_j] = j;
      // The previous store's part of this line, when the axes agree.
      int prev_lo = 0, prev_hi = 0;
      if (pr && j >= pr->j0 && j < pr->j1) {
        prev_lo = pr->i0;
        prev_hi = pr->i1;
      }
      int i = r.i0;
      while (i < r.i1) {
        p[layout.axis_i] = i;
        const int z = p[2];
        int end = r.i1;  // end of the piece starting at i
        Source src;
        int owner = -1;
        // Home slab first (never sent), then the previous store, then the owner's slab.
        if (home.contains(z)) {
          src = Source::home;
          if (z_along_line) end = std::min(end, home.z_end);
        } else if (i >= prev_lo && i < prev_hi) {  // empty range unless the axes agree
          src = Source::previous;
          end = std::min(end, prev_hi);
          if (z_along_line && z < home.z_begin) end = std::min(end, home.z_begin);
        } else {
          src = Source::remote;
          owner = home_owner(nz, ranks, z);
          if (z_along_line) {
            end = std::min(end, home_slab(nz, ranks, owner).z_end);
            if (z < home.z_begin) end = std::min(end, home.z_begin);
          }
          if (i < prev_lo) end = std::min(end, prev_lo);
        }
        piece(p, j, k, i, end, src, owner);
        i = end;
      }
    }
  }
}

// Stride of axis `a` in a home slab's x-fastest arrays.
size_t home_stride(const HomeSlab& h, int a) { return a == 0 ? 1 : a == 1 ? size_t(h.dims[0]) : size_t(h.dims[0]) * h.dims[1]; }

// n records of the home slab from voxel p on along the i axis of principal axis k:
// contiguous in the slab's axis order when it has them, else strided (stride si)
// through the x-fastest arrays (k = z is contiguous there anyway).
void copy_home_line(const HomeSlab& home, int axis_k, const int* p, int n, size_t si, uint32_t* dst) {
  if (axis_k != 2 && home.has_orders()) {
    const uint32_t* src = home.record(axis_k, p[0], p[1], p[2]);
    std::copy_n(src, n, dst);
    return;
  }
  const size_t h0 = home.index(p[0], p[1], p[2]);
  for (int t = 0; t < n; ++t) dst[t] = pack_voxel(home.classes[h0 + t * si], home.normals[h0 + t * si]);
}

template <class Buffer>
void append_home_line(const HomeSlab& home, int axis_k, const int* p, int n, size_t si, Buffer* out) {
  const size_t at = out->size();
  out->resize(at + n);
  copy_home_line(home, axis_k, p, n, si, out->data() + at);
}

template <class Buffer>
void append_stream(const HomeSlab& home, const StoreLayout& new_d, const StoreLayout& old_d, Buffer* out) {
  if (home.range.size() == 0) return;
  // The receiver takes, in walk order, every voxel that is neither in its own
  // slab nor in its previous store from the slab's owner. Voxels of the
  // receiver's own slab are never in ours, so walking new_d with no home
  // (one rank, so no owner splits) and keeping the non-previous voxels of our
  // slab yields exactly the stream it expects from us.
  const size_t si = home_stride(home, new_d.axis_i);
  const bool z_along_line = new_d.axis_i == 2;
  for_each_piece(new_d, old_d, SlabRange{0, 0}, home.dims[2], 1,
                 [&](const int* p, int, int, int i0, int i1, Source src, int) {
                   if (src == Source::previous) return;
                   if (z_along_line) {
                     i0 = std::max(i0, home.range.z_begin);
                     i1 = std::min(i1, home.range.z_end);
                   } else if (!home.range.contains(p[2])) {
                     return;
                   }
                   if (i0 >= i1) return;
                   int q[3] = {p[0], p[1], p[2]};
                   q[new_d.axis_i] = i0;
                   append_home_line(home, new_d.axis_k, q, i1 - i0, si, out);
                 },
                 [](int) {});
}

}  // namespace

void pack_for_rank(const HomeSlab& home, const StoreLayout& new_d, const StoreLayout& old_d, std::vector<uint32_t>* out) {
  out->clear();
  append_for_rank(home, new_d, old_d, out);
}

void append_for_rank(const HomeSlab& home, const StoreLayout& new_d, const StoreLayout& old_d, std::vector<uint32_t>* out) {
  append_stream(home, new_d, old_d, out);
}
void append_for_rank(const HomeSlab& home, const StoreLayout& new_d, const StoreLayout& old_d, StoreSlice* out) {
  append_stream(home, new_d, old_d, out);
}

void update_store(ModuleStore& store, const StoreLayout& layout, const HomeSlab& home, int ranks,
                  const std::vector<std::vector<uint32_t>>& received) {
  std::vector<VoxelStream> streams(received.size());
  for (size_t r = 0; r < received.size(); ++r)
    streams[r] = {reinterpret_cast<const uint8_t*>(received[r].data()), received[r].size()};
  update_store(store, layout, home, ranks, streams);
}

void update_store(ModuleStore& store, const StoreLayout& layout, const HomeSlab& home, int ranks,
                  const std::vector<VoxelStream>& received) {
  const StoreLayout& pl = store.layout;
  std::vector<StoreSlice> next(layout.rects.size());
  std::vector<std::vector<uint32_t>> next_segments(layout.rects.size());
  std::vector<uint8_t> kept(layout.rects.size(), 0);  // slice moved over whole, with its summaries
  std::vector<size_t> cursor(ranks, 0);  // next unread voxel of each sender's stream
  const int nz = home.dims[2];
  const size_t si = home_stride(home, layout.axis_i);
  // Arrays of previous slices no longer read, reused for the new ones: after an axis
  // change every one (no piece comes from them), else a changed slice's once it is built.
  // Fresh arrays of a 20 MiB store were page faults and zeroing on the switch frame.
  std::vector<StoreSlice> spare;
  const bool same_axes = pl.axis_k == layout.axis_k && pl.axis_i == layout.axis_i;
  if (!same_axes) spare = std::move(store.slices);
  int at_k = INT_MIN;     // slice being written
  uint32_t* dst = nullptr;
  size_t o = 0;
  // Summaries of the slices built here, each as soon as it is whole (its voxels are still
  // in cache: a pass over the whole store after it was built cost 1-3 ms more on a switch).
  std::vector<std::vector<uint32_t>> spare_segments;  // as `spare`, for the summaries
  if (!same_axes) spare_segments = std::move(store.segments);
  auto summarize = [&](size_t n) {
    if (next_segments[n].capacity() == 0) {
      while (!spare_segments.empty() && spare_segments.back().capacity() == 0) spare_segments.pop_back();
      if (!spare_segments.empty()) {
        next_segments[n] = std::move(spare_segments.back());
        spare_segments.pop_back();
      }
    }
    summarize_slice(layout.rects[n], next[n].data(), &next_segments[n]);
  };
  std::vector<uint8_t> summarized(layout.rects.size(), 0);
  auto done_with = [&](int k) {  // previous slice k is read no more; new slice k is whole
    if (same_axes && k >= pl.k_begin && k < pl.k_end && store.slices[k - pl.k_begin].capacity())
      spare.push_back(std::move(store.slices[k - pl.k_begin]));
    if (same_axes && k >= pl.k_begin && k < pl.k_end && size_t(k - pl.k_begin) < store.segments.size() &&
        store.segments[k - pl.k_begin].capacity())
      spare_segments.push_back(std::move(store.segments[k - pl.k_begin]));
    if (k >= layout.k_begin && k < layout.k_end && !kept[k - layout.k_begin]) {
      summarize(size_t(k - layout.k_begin));
      summarized[k - layout.k_begin] = 1;
    }
  };
  for_each_piece(layout, pl, home.range, nz, ranks, [&](const int* p, int, int k, int i0, int i1, Source src, int owner) {
    if (k != at_k) {
      if (at_k != INT_MIN) done_with(at_k);
      at_k = k;
      StoreSlice& v = next[k - layout.k_begin];
      if (!spare.empty()) {
        v = std::move(spare.back());
        spare.pop_back();
      }
      v.resize(layout.rects[k - layout.k_begin].voxels());
      dst = v.data();
      o = 0;
    }
    const int n = i1 - i0;
    if (src == Source::home) {
      copy_home_line(home, layout.axis_k, p, n, si, dst + o);
    } else if (src == Source::previous) {
      const int kp = p[pl.axis_k];
      const SliceRect& r = pl.rects[kp - pl.k_begin];
      const size_t base = size_t(p[pl.axis_j] - r.j0) * (r.i1 - r.i0) + (p[pl.axis_i] - r.i0);  // same axes: contiguous
      std::copy_n(store.slices[kp - pl.k_begin].begin() + base, n, dst + o);
    } else {
      const VoxelStream& stream = received[owner];
      if (cursor[owner] + n > stream.voxels)
        throw std::runtime_error("module exchange: rank " + std::to_string(owner) + " sent too few voxels");
      std::memcpy(dst + o, stream.bytes + cursor[owner] * sizeof(uint32_t), size_t(n) * sizeof(uint32_t));
      cursor[owner] += n;
    }
    o += n;
  },
  [&](int k) {
    next[k - layout.k_begin] = std::move(store.slices[k - pl.k_begin]);
    if (size_t(k - pl.k_begin) < store.segments.size())
      next_segments[k - layout.k_begin] = std::move(store.segments[k - pl.k_begin]);
    kept[k - layout.k_begin] = 1;
  });
  for (int r = 0; r < ranks; ++r)
    if (cursor[r] != received[r].voxels)
      throw std::runtime_error("module exchange: rank " + std::to_string(r) + " sent " +
                               std::to_string(received[r].voxels) + " voxels, " + std::to_string(cursor[r]) +
                               " expected");
  // Slices with empty rectangles (or empty lines) got no piece: size them (empty).
  if (at_k != INT_MIN) done_with(at_k);
  for (size_t n = 0; n < next.size(); ++n) next[n].resize(layout.rects[n].voxels());
  // The rest: slices that got no piece (empty), and kept ones that had no summaries.
  for (size_t n = 0; n < next.size(); ++n) {
    const bool whole = next_segments[n].size() == size_t(segments_per_row(layout.rects[n])) *
                                                      std::max(0, layout.rects[n].j1 - layout.rects[n].j0);
    if (!summarized[n] && !(kept[n] && whole)) summarize(n);
  }
  store.slices = std::move(next);
  store.segments = std::move(next_segments);
  store.layout = layout;
}

}  // namespace sw
