// metrics.cpp: voxel balance, overlapping pixels and bytes moved of a partition.
#include "partition/metrics.h"

#include <algorithm>
#include <cmath>
#include <map>

namespace sw {

std::vector<int> final_owner_map(const Partition& p, const ViewFactorization& f, int width, int height) {
  // owner[q] for every intermediate column q in [0, extent): final ranges are unions of
  // whole columns, the ends reaching to -inf / +inf.
  const int E = std::max(p.extent, 1);
  std::vector<int> owner(E, -1);
  for (const Module& m : p.modules) {
    if (!m.owns_final) continue;
    int lo = std::max(m.final_lo, 0), hi = std::min(m.final_hi, E);
    for (int q = lo; q < hi; ++q) owner[q] = m.rank;
  }
  const Affine2 ifi = f.image_from_intermediate.inverse();  // the warp's intermediate_from_image
  std::vector<int> map(size_t(width) * height, -1);
  for (int r = 0; r < height; ++r)
    for (int c = 0; c < width; ++c) {
      double u, v;
      ifi.apply(c + 0.5, r + 0.5, &u, &v);
      double q = std::floor(p.cut_axis == CutAxis::u ? u : v);
      int qi = q < 0 ? 0 : (q >= E ? E - 1 : static_cast<int>(q));
      map[size_t(r) * width + c] = owner[qi];
    }
  return map;
}

namespace {

// Sum over pixels of (cover - 1)+ for a set of rectangles (u range x v range).
int64_t overlap_of(const std::vector<const Module*>& group) {
  if (group.size() < 2) return 0;
  int u0 = INT_MAX, u1 = INT_MIN, v0 = INT_MAX, v1 = INT_MIN;  // bounding box of the group
  for (const Module* m : group) {
    u0 = std::min(u0, m->region_u.lo);
    u1 = std::max(u1, m->region_u.hi);
    v0 = std::min(v0, m->region_v.lo);
    v1 = std::max(v1, m->region_v.hi);
  }
  const int w = u1 - u0, h = v1 - v0;
  std::vector<int32_t> d(size_t(w + 1) * (h + 1), 0);  // 2D difference array of the cover count
  for (const Module* m : group) {
    int a = m->region_u.lo - u0, b = m->region_u.hi - u0, c = m->region_v.lo - v0, e = m->region_v.hi - v0;
    d[size_t(c) * (w + 1) + a] += 1;
    d[size_t(c) * (w + 1) + b] -= 1;
    d[size_t(e) * (w + 1) + a] -= 1;
    d[size_t(e) * (w + 1) + b] += 1;
  }
  int64_t extra = 0;
  std::vector<int32_t> col(w + 1, 0);  // running sums down the rows
  for (int y = 0; y < h; ++y) {
    int32_t run = 0;  // running sum along the row
    for (int x = 0; x < w; ++x) {
      col[x] += d[size_t(y) * (w + 1) + x];
      run += col[x];
      if (run > 1) extra += run - 1;
    }
  }
  return extra;
}

int64_t area(const Module& m) { return int64_t(m.region_u.size()) * m.region_v.size(); }

}  // namespace

PartitionMetrics partition_metrics(const Partition& p, const ViewFactorization& f, int width, int height) {
  PartitionMetrics r;
  r.ranks = p.ranks();
  int64_t total = 0, total_nt = 0;
  for (const Module& m : p.modules) {
    r.empty_modules += m.empty ? 1 : 0;
    r.max_voxels = std::max(r.max_voxels, m.voxel_count);
    r.max_nontransparent = std::max(r.max_nontransparent, m.nontransparent_count);
    total += m.voxel_count;
    total_nt += m.nontransparent_count;
  }
  r.mean_voxels = r.ranks ? double(total) / r.ranks : 0;
  r.mean_nontransparent = r.ranks ? double(total_nt) / r.ranks : 0;

  // Compositing groups: who blends with whom.
  std::map<int, std::vector<const Module*>> groups;
  for (const Module& m : p.modules) {
    if (m.empty) continue;
    if (p.compositing == Compositing::over || p.compositing == Compositing::binary_swap) groups[0].push_back(&m);
    if (p.compositing == Compositing::over_then_merge) groups[m.col].push_back(&m);
  }
  for (auto& g : groups) r.overlap_pixels += overlap_of(g.second);

  int64_t exchange_pixels = 0;  // partial-image pixels sent
  if (p.compositing == Compositing::over || p.compositing == Compositing::binary_swap) {
    for (const Module& m : p.modules) {
      if (m.empty) continue;
      Range cut = p.cut_axis == CutAxis::u ? m.region_u : m.region_v;
      Range across = p.cut_axis == CutAxis::u ? m.region_v : m.region_u;
      int64_t kept = int64_t(intersect(cut, m.strip).size()) * across.size();  // stays in its own tile
      exchange_pixels += area(m) - kept;
    }
  } else if (p.compositing == Compositing::over_then_merge) {
    for (const Module& m : p.modules)
      if (!m.empty && !m.owns_final) exchange_pixels += area(m);  // slab -> its column's root
  }
  r.exchange_bytes = exchange_pixels * kBytesPerPixel;

  // Final pixels that can read the intermediate image: floor(u) in [-1, width), floor(v) in [-1, height).
  std::vector<int> owner = final_owner_map(p, f, width, height);
  const Affine2 ifi = f.image_from_intermediate.inverse();
  int64_t gathered = 0;  // pixels sent to rank 0
  for (int rr = 0; rr < height; ++rr)
    for (int c = 0; c < width; ++c) {
      double u, v;
      ifi.apply(c + 0.5, rr + 0.5, &u, &v);
      double fu = std::floor(u), fv = std::floor(v);
      if (fu < -1 || fu >= f.inter_width || fv < -1 || fv >= f.inter_height) continue;
      ++r.final_pixels;
      if (owner[size_t(rr) * width + c] != 0) ++gathered;
    }
  r.gather_bytes = gathered * kBytesPerPixel;
  return r;
}

}  // namespace sw
