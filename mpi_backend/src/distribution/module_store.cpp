// module_store.cpp: module layouts, the exchange's packing and assembly.
#include "distribution/module_store.h"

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

StoreLayout layout_of(const Module& m, const Partition& p, const ViewFactorization& f) {
  StoreLayout l;
  l.axis_k = f.axis_k;
  l.axis_i = f.axis_i;
  l.axis_j = f.axis_j;
  if (m.empty) return l;
  l.k_begin = m.slices.lo;
  l.k_end = m.slices.hi;
  for (int k = l.k_begin; k < l.k_end; ++k) {
    Range need = m.needed_at(k);  // voxel lines along the cut axis
    SliceRect r;
    if (need.empty()) {
      l.rects.push_back(r);
      continue;
    }
    if (p.cut_axis == CutAxis::v) r = {0, f.ni, need.lo, need.hi};  // whole lines j
    else r = {need.lo, need.hi, 0, f.nj};                            // part of every line: i range
    l.rects.push_back(r);
  }
  return l;
}

LineSource ModuleStore::line_source() const {
  return [this](int j, int k) {
    LineData d;
    if (k < layout.k_begin || k >= layout.k_end) return d;
    const SliceRect& r = layout.rects[k - layout.k_begin];
    if (j < r.j0 || j >= r.j1 || r.i1 <= r.i0) return d;
    // uint32 voxel = two uint16 (class, normal) on a little-endian host: stride 2.
    const uint16_t* row = reinterpret_cast<const uint16_t*>(voxels.data() + slice_offset[k - layout.k_begin] +
                                                            size_t(j - r.j0) * (r.i1 - r.i0));
    d.cls = row - 2 * ptrdiff_t(r.i0);
    d.nrm = d.cls + 1;
    d.stride = 2;
    d.i_begin = r.i0;
    d.i_end = r.i1;
    return d;
  };
}

namespace {

// Calls visit(x, y, z) for every voxel of `layout` in walk order: slice k
// ascending, then j, then i.
template <class Visit>
void walk(const StoreLayout& layout, Visit visit) {
  int p[3];
  for (int k = layout.k_begin; k < layout.k_end; ++k) {
    const SliceRect& r = layout.rects[k - layout.k_begin];
    p[layout.axis_k] = k;
    for (int j = r.j0; j < r.j1; ++j) {
      p[layout.axis_j] = j;
      for (int i = r.i0; i < r.i1; ++i) {
        p[layout.axis_i] = i;
        visit(p[0], p[1], p[2]);
      }
    }
  }
}

}  // namespace

void pack_for_rank(const HomeSlab& home, const StoreLayout& new_d, const StoreLayout& old_d, std::vector<uint32_t>* out) {
  out->clear();
  if (home.range.size() == 0) return;
  walk(new_d, [&](int x, int y, int z) {
    if (!home.range.contains(z) || old_d.contains(x, y, z)) return;
    size_t n = home.index(x, y, z);
    out->push_back(pack_voxel(home.classes[n], home.normals[n]));
  });
}

ModuleStore assemble_store(const StoreLayout& layout, const HomeSlab& home, const ModuleStore& previous, int ranks,
                           const std::vector<std::vector<uint32_t>>& received) {
  ModuleStore s;
  s.layout = layout;
  size_t total = 0;
  for (const SliceRect& r : layout.rects) {
    s.slice_offset.push_back(total);
    total += r.voxels();
  }
  s.voxels.resize(total);
  std::vector<size_t> cursor(ranks, 0);  // next unread voxel of each sender's stream
  const int nz = home.dims[2];
  // Index of voxel (x, y, z) in the previous store (it must contain it).
  auto previous_at = [&](int x, int y, int z) {
    const StoreLayout& pl = previous.layout;
    const int p[3] = {x, y, z};
    const int k = p[pl.axis_k];
    const SliceRect& r = pl.rects[k - pl.k_begin];
    return previous.voxels[previous.slice_offset[k - pl.k_begin] + size_t(p[pl.axis_j] - r.j0) * (r.i1 - r.i0) +
                           (p[pl.axis_i] - r.i0)];
  };
  size_t o = 0;
  walk(layout, [&](int x, int y, int z) {
    uint32_t v;
    if (home.range.contains(z)) {
      size_t n = home.index(x, y, z);
      v = pack_voxel(home.classes[n], home.normals[n]);
    } else if (previous.layout.contains(x, y, z)) {
      v = previous_at(x, y, z);
    } else {
      int from = home_owner(nz, ranks, z);
      const std::vector<uint32_t>& stream = received[from];
      if (cursor[from] >= stream.size())
        throw std::runtime_error("module exchange: rank " + std::to_string(from) + " sent too few voxels");
      v = stream[cursor[from]++];
    }
    s.voxels[o++] = v;
  });
  for (int r = 0; r < ranks; ++r)
    if (cursor[r] != received[r].size())
      throw std::runtime_error("module exchange: rank " + std::to_string(r) + " sent " +
                               std::to_string(received[r].size()) + " voxels, " + std::to_string(cursor[r]) +
                               " expected");
  return s;
}

}  // namespace sw
