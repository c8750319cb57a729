// column_cost.cpp: projections of the non-transparent mask and the per-view nk x n_cut cost table.
#include "partition/column_cost.h"

#include <algorithm>
#include <atomic>
#include <stdexcept>
#include <string>

namespace sw {

namespace {

// The two axes other than a, lower first: (the faster index, the slower index) of along[a].
void other_axes(int a, int* fast, int* slow) {
  *fast = a == 0 ? 1 : 0;
  *slow = a == 2 ? 1 : 2;
}

}  // namespace

int64_t CostProjections::line(int k_axis, int k, int line_axis, int l) const {
  int summed = 3 - k_axis - line_axis;  // the axis a line runs along
  int fast, slow;
  other_axes(summed, &fast, &slow);
  int at_fast = fast == k_axis ? k : l, at_slow = slow == k_axis ? k : l;
  return along[summed][size_t(at_slow) * dims[fast] + at_fast];
}

CostProjections cost_projections(const std::vector<uint8_t>& mask, std::array<int, 3> dims) {
  const size_t nx = dims[0], ny = dims[1], nz = dims[2];
  if (mask.size() != nx * ny * nz) throw std::invalid_argument("cost_projections: mask size does not match dims");
  CostProjections p;
  p.dims = dims;
  p.along[0].assign(nz * ny, 0);  // [z][y]
  p.along[1].assign(nz * nx, 0);  // [z][x]
  p.along[2].assign(ny * nx, 0);  // [y][x]
  for (size_t z = 0; z < nz; ++z)
    for (size_t y = 0; y < ny; ++y) {
      const uint8_t* row = &mask[(z * ny + y) * nx];  // voxels (., y, z)
      int64_t row_sum = 0;                            // non-transparent voxels in this x line
      for (size_t x = 0; x < nx; ++x) {
        int64_t m = row[x] ? 1 : 0;
        row_sum += m;
        p.along[1][z * nx + x] += m;
        p.along[2][y * nx + x] += m;
      }
      p.along[0][z * ny + y] = row_sum;
      p.total += row_sum;
    }
  return p;
}

uint64_t new_cost_projections_id() {
  static std::atomic<uint64_t> next{0};
  return ++next;
}

int64_t ColumnCost::sum(int k, Range lines) const {
  Range r = intersect(lines, Range{0, n_cut});
  if (r.empty()) return 0;
  const int64_t* pre = &prefix[size_t(k) * (n_cut + 1)];
  return pre[r.hi] - pre[r.lo];
}

static void build_prefix(ColumnCost* c) {
  c->prefix.assign(size_t(c->nk) * (c->n_cut + 1), 0);
  for (int k = 0; k < c->nk; ++k) {
    int64_t* pre = &c->prefix[size_t(k) * (c->n_cut + 1)];
    for (int l = 0; l < c->n_cut; ++l) pre[l + 1] = pre[l] + c->at(k, l);
  }
}

size_t held_bytes(const ColumnCost& t) { return (t.count.capacity() + t.prefix.capacity()) * sizeof(int64_t); }

size_t held_bytes(const CostProjections& p) {
  size_t n = 0;
  for (const auto& a : p.along) n += a.capacity() * sizeof(int64_t);
  return n;
}

ColumnCost make_column_cost(int nk, int n_cut, std::vector<int64_t> count) {
  if (nk < 0 || n_cut < 0 || count.size() != size_t(nk) * n_cut)
    throw std::invalid_argument("make_column_cost: " + std::to_string(count.size()) + " counts for " +
                                std::to_string(nk) + " x " + std::to_string(n_cut) + " lines");
  ColumnCost c;
  c.nk = nk;
  c.n_cut = n_cut;
  c.count = std::move(count);
  build_prefix(&c);
  return c;
}

ColumnCost uniform_column_cost(int nk, int n_cut, int n_other) {
  ColumnCost c;
  c.nk = nk;
  c.n_cut = n_cut;
  c.count.assign(size_t(nk) * n_cut, n_other);
  build_prefix(&c);
  return c;
}

ColumnCost column_cost(const CostProjections& p, int k_axis, int line_axis) {
  if (k_axis < 0 || k_axis > 2 || line_axis < 0 || line_axis > 2 || k_axis == line_axis)
    throw std::invalid_argument("column_cost: k_axis and line_axis must be two different axes in 0..2");
  ColumnCost c;
  c.nk = p.dims[k_axis];
  c.n_cut = p.dims[line_axis];
  c.count.resize(size_t(c.nk) * c.n_cut);
  for (int k = 0; k < c.nk; ++k)
    for (int l = 0; l < c.n_cut; ++l) c.count[size_t(k) * c.n_cut + l] = p.line(k_axis, k, line_axis, l);
  build_prefix(&c);
  return c;
}

ColumnCost column_cost_for(const ViewFactorization& f, CutAxis axis, const CostProjections* p) {
  int line_axis = axis == CutAxis::u ? f.axis_i : f.axis_j;
  int n_cut = axis == CutAxis::u ? f.ni : f.nj, n_other = axis == CutAxis::u ? f.nj : f.ni;
  if (!p) return uniform_column_cost(f.nk, n_cut, n_other);
  std::array<int, 3> fd{0, 0, 0};
  fd[f.axis_i] = f.ni;
  fd[f.axis_j] = f.nj;
  fd[f.axis_k] = f.nk;
  if (fd != p->dims)
    throw std::invalid_argument("cost projections are for a " + std::to_string(p->dims[0]) + "x" +
                                std::to_string(p->dims[1]) + "x" + std::to_string(p->dims[2]) +
                                " volume, the view factorization for " + std::to_string(fd[0]) + "x" +
                                std::to_string(fd[1]) + "x" + std::to_string(fd[2]));
  return column_cost(*p, f.axis_k, line_axis);
}

namespace {
thread_local ColumnCostCacheStats cache_stats;
}  // namespace

const ColumnCostCacheStats& column_cost_cache_stats() { return cache_stats; }

std::shared_ptr<const ColumnCost> shared_column_cost_for(const ViewFactorization& f, CutAxis axis,
                                                         const CostProjections* p) {
  struct Entry {
    std::array<int, 4> key{};            // k axis, line axis, n_cut, nk (uniform: -1, n_other, n_cut, nk)
    std::array<int, 3> dims{};           // the projections' dims (uniform: zeros)
    std::vector<int64_t> source;         // the projection the table was built from (uniform: empty)
    uint64_t id = 0;                     // the projections' id (0: none)
    std::shared_ptr<const ColumnCost> table;
    uint64_t used = 0;                   // last use (replacement: the least recent)
  };
  constexpr size_t kEntries = 3;         // both cut axes of a view, and one more
  thread_local std::vector<Entry> cache;
  thread_local uint64_t clock = 0;
  // Tables pushed out of the cache that their caller still holds (a data set keeps its axes' tables,
  // the engine's Dataset::axis_table): found again by their projections' id while someone holds them.
  // The pool cut four data sets' orbits one after another, and three entries kept none of the last.
  struct Held {
    std::array<int, 4> key{};
    std::array<int, 3> dims{};
    uint64_t id = 0;
    std::weak_ptr<const ColumnCost> table;
  };
  thread_local std::vector<Held> held;
  const int line_axis = axis == CutAxis::u ? f.axis_i : f.axis_j;
  const int n_cut = axis == CutAxis::u ? f.ni : f.nj, n_other = axis == CutAxis::u ? f.nj : f.ni;
  std::array<int, 4> key = p ? std::array<int, 4>{f.axis_k, line_axis, n_cut, f.nk}
                             : std::array<int, 4>{-1, n_other, n_cut, f.nk};
  const std::vector<int64_t>* source = p ? &p->along[3 - f.axis_k - line_axis] : nullptr;
  for (Entry& e : cache)
    if (e.key == key && (!p || (e.dims == p->dims && ((p->id != 0 && e.id == p->id) || e.source == *source)))) {
      if (p && !(p->id != 0 && e.id == p->id)) ++cache_stats.compared;
      if (p) e.id = p->id;  // the same counts under this id
      e.used = ++clock;
      return e.table;
    }
  std::shared_ptr<const ColumnCost> table;
  held.erase(std::remove_if(held.begin(), held.end(), [](const Held& h) { return h.table.expired(); }), held.end());
  for (auto h = held.begin(); p && p->id != 0 && h != held.end(); ++h)
    if (h->key == key && h->dims == p->dims && h->id == p->id && (table = h->table.lock())) {
      held.erase(h);
      break;
    }
  if (!table) {
    table = std::make_shared<const ColumnCost>(column_cost_for(f, axis, p));  // checks the dims
    ++cache_stats.built;
  }
  if (cache.size() < kEntries) cache.emplace_back();
  Entry& e = *std::min_element(cache.begin(), cache.end(), [](const Entry& a, const Entry& b) { return a.used < b.used; });
  if (e.table && e.id != 0 && e.table.use_count() > 1) held.push_back({e.key, e.dims, e.id, e.table});
  e.key = key;
  e.dims = p ? p->dims : std::array<int, 3>{};
  e.id = p ? p->id : 0;
  if (p) e.source.assign(source->begin(), source->end());  // (a table found held: its counts copied again)
  else e.source.clear();
  e.table = table;
  e.used = ++clock;
  return table;
}

}  // namespace sw
