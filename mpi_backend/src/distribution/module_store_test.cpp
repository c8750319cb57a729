// module_store_test.cpp: the exchange rebuilds every rank's module exactly and moves only what changed.
#include "distribution/module_store.h"

#include <gtest/gtest.h>

#include <cstdio>

#include "phantoms.h"
#include "view/view.h"

namespace sw {
namespace {

struct Truth {
  Volume vol;
  std::vector<uint16_t> classes, normals;
};

Truth make_truth(std::array<int, 3> dims, Vec3 spacing = {1, 1.3, 0.9}) {
  Truth t{test::make_blobs(dims[0], dims[1], dims[2], spacing), {}, {}};
  ClassQuantizer q = make_quantizer(t.vol);
  t.classes = quantize_volume(t.vol, q);
  t.normals = compute_normals(t.vol);
  return t;
}

// Home slabs built the way the pool does: each from its own slices plus a halo.
std::vector<HomeSlab> make_homes(const Truth& t, int P) {
  std::vector<HomeSlab> homes;
  ClassQuantizer q = make_quantizer(t.vol);
  const int nz = t.vol.dims[2];
  for (int r = 0; r < P; ++r) {
    SlabRange range = home_slab(nz, P, r);
    int za = std::max(0, range.z_begin - 1), zb = std::min(nz, range.z_end + 1);
    Volume part = t.vol;
    part.dims[2] = std::max(0, zb - za);
    part.data.assign(t.vol.data.begin() + t.vol.index(0, 0, za), t.vol.data.begin() + t.vol.index(0, 0, za) + part.voxel_count());
    homes.push_back(classify_slab(part, za, t.vol.dims, range, q));
  }
  return homes;
}

// The view at (azimuth, elevation) factorized for t's volume, and its 1-D partition over P ranks.
struct ViewCase {
  ViewFactorization f;
  Partition part;
};
ViewCase view_case(const Truth& t, double azimuth, double elevation, int P) {
  View v;
  v.azimuth = azimuth;
  v.elevation = elevation;
  ViewCase c;
  c.f = factorize(image_from_voxel(v, t.vol.dims, t.vol.spacing), t.vol.dims, t.vol.spacing);
  PartitionOptions o;
  o.ranks = P;
  c.part = make_partition("1d", c.f, o);
  return c;
}

// Runs one exchange among P simulated ranks; returns the voxels moved.
size_t exchange(const std::vector<HomeSlab>& homes, std::vector<ModuleStore>& stores,
                const std::vector<StoreLayout>& next) {
  const int P = static_cast<int>(homes.size());
  std::vector<std::vector<std::vector<uint32_t>>> inbox(P, std::vector<std::vector<uint32_t>>(P));
  size_t moved = 0;
  for (int s = 0; s < P; ++s)
    for (int d = 0; d < P; ++d) {
      if (d == s) continue;
      pack_for_rank(homes[s], next[d], stores[d].layout, &inbox[d][s]);
      moved += inbox[d][s].size();
    }
  for (int d = 0; d < P; ++d) update_store(stores[d], next[d], homes[d], P, inbox[d]);
  return moved;
}

void expect_stores_match(const Truth& t, const std::vector<ModuleStore>& stores) {
  for (const ModuleStore& s : stores) {
    const StoreLayout& l = s.layout;
    ASSERT_EQ(s.slices.size(), l.rects.size());
    int p[3];
    for (int k = l.k_begin; k < l.k_end; ++k) {
      const SliceRect& r = l.rects[k - l.k_begin];
      ASSERT_EQ(s.slices[k - l.k_begin].size(), r.voxels());
      p[l.axis_k] = k;
      for (int j = r.j0; j < r.j1; ++j)
        for (int i = r.i0; i < r.i1; ++i) {
          p[l.axis_j] = j;
          p[l.axis_i] = i;
          size_t n = t.vol.index(p[0], p[1], p[2]);
          ASSERT_EQ(s.at(k, j, i), pack_voxel(t.classes[n], t.normals[n])) << "voxel " << p[0] << "," << p[1] << "," << p[2];
        }
      // The line source's segment summaries: exactly the class min | max << 16 of each
      // segment's stored voxels (a narrower one would make the encoder skip visible voxels).
      const LineSource src = s.line_source();
      for (int j = r.j0; j < r.j1; ++j) {
        const LineData d = src(j, k);
        ASSERT_NE(d.segments, nullptr) << "slice " << k << " line " << j << " has no summaries";
        for (int seg = r.i0 >> kSegmentShift; seg <= (r.i1 - 1) >> kSegmentShift; ++seg) {
          uint32_t lo = 0xffff, hi = 0;
          for (int i = std::max(r.i0, seg << kSegmentShift); i < std::min(r.i1, (seg + 1) << kSegmentShift); ++i) {
            lo = std::min<uint32_t>(lo, s.at(k, j, i) & 0xffff);
            hi = std::max<uint32_t>(hi, s.at(k, j, i) & 0xffff);
          }
          ASSERT_EQ(d.segments[seg], lo | (hi << 16)) << "slice " << k << " line " << j << " segment " << seg;
        }
      }
    }
  }
}

// The store's encoding with its segment summaries equals the one that reads every voxel,
// bit for bit, for a classification that leaves most classes transparent.
void expect_encodings_match(const std::vector<ModuleStore>& stores, std::array<int, 3> dims) {
  std::vector<float> alpha(1 << 16, 0.0f);
  for (size_t c = 0; c < alpha.size(); c += 7) alpha[c] = 0.5f;  // sparse visible classes
  int checked = 0;  // stores holding voxels, compared
  for (const ModuleStore& s : stores) {
    if (s.layout.voxels() == 0) continue;
    ++checked;
    EncodeInput in;
    in.dims = dims;
    in.alpha = &alpha;
    in.axis_k = s.layout.axis_k;
    in.k_begin = s.layout.k_begin;
    in.k_end = s.layout.k_end;
    in.line_source = s.line_source();
    const RleVolume<VoxelShaded> fast = encode_rle<VoxelShaded>(in);
    in.line_source = [src = s.line_source()](int j, int k) {
      LineData d = src(j, k);
      d.segments = nullptr;
      return d;
    };
    const RleVolume<VoxelShaded> full = encode_rle<VoxelShaded>(in);
    ASSERT_EQ(fast.line_runs, full.line_runs);
    ASSERT_EQ(fast.runs.size(), full.runs.size());
    ASSERT_GT(full.voxels.size(), 0u) << "the classification must keep some voxels";
    for (size_t n = 0; n < full.runs.size(); ++n)
      ASSERT_TRUE(fast.runs[n].begin == full.runs[n].begin && fast.runs[n].end == full.runs[n].end &&
                  fast.runs[n].data == full.runs[n].data);
    ASSERT_EQ(fast.voxels.size(), full.voxels.size());
    for (size_t n = 0; n < full.voxels.size(); ++n)
      ASSERT_TRUE(fast.voxels[n].cls == full.voxels[n].cls && fast.voxels[n].normal == full.voxels[n].normal);
  }
  EXPECT_GT(checked, 0) << "every store is empty: no encoding compared";
}

std::vector<StoreLayout> layouts(const std::string& method, const View& v, const Volume& vol, int P) {
  ViewFactorization f = factorize(image_from_voxel(v, vol.dims, vol.spacing), vol.dims, vol.spacing);
  PartitionOptions o;
  o.ranks = P;
  Partition part = make_partition(method, f, o);
  std::vector<StoreLayout> out;
  for (const Module& m : part.modules) out.push_back(layout_of(m, part, f));
  return out;
}

TEST(ModuleStore, HomeSlabsReproduceSerialNormalsAndClasses) {
  Truth t = make_truth({17, 13, 11});
  for (int P : {1, 2, 3, 5, 8, 13}) {
    std::vector<HomeSlab> homes = make_homes(t, P);
    for (int z = 0; z < t.vol.dims[2]; ++z) {
      const HomeSlab& h = homes[home_owner(t.vol.dims[2], P, z)];
      ASSERT_TRUE(h.range.contains(z));
      for (int y = 0; y < t.vol.dims[1]; ++y)
        for (int x = 0; x < t.vol.dims[0]; ++x) {
          ASSERT_EQ(h.classes[h.index(x, y, z)], t.classes[t.vol.index(x, y, z)]);
          ASSERT_EQ(h.normals[h.index(x, y, z)], t.normals[t.vol.index(x, y, z)]);
        }
    }
  }
}

TEST(ModuleStore, ExchangeBuildsExactModulesAndMovesOnlyChanges) {
  Truth t = make_truth({23, 19, 17});
  for (int P : {1, 2, 3, 4, 7}) {
   for (bool orders : {false, true}) {  // lines read strided from the x-fastest slab, or from its axis orders
    SCOPED_TRACE("P=" + std::to_string(P) + (orders ? " with axis orders" : " x-fastest only"));
    std::vector<HomeSlab> homes = make_homes(t, P);
    if (orders)
      for (HomeSlab& h : homes) build_axis_orders(h);
    std::vector<ModuleStore> stores(P);
    for (auto& s : stores) s.layout.axis_k = 2;
    int unchanged = 0;  // steps whose partition is the last one's (they must move nothing)
    // An orbit that crosses principal axes and methods.
    struct Step {
      double az, el;
      const char* method;
    } steps[] = {{10, 5, "1d"}, {10, 5, "1d"}, {12, 5, "1d"}, {80, 5, "1d"}, {80, 5, "2d"}, {80, 60, "sheared"},
                 {200, -30, "volume"}, {200, -30, "slice"}};
    for (const Step& st : steps) {
      View v;
      v.azimuth = st.az;
      v.elevation = st.el;
      std::vector<StoreLayout> next = layouts(st.method, v, t.vol, P);
      bool same = true;
      for (int r = 0; r < P; ++r) same = same && next[r] == stores[r].layout;
      size_t moved = exchange(homes, stores, next);
      expect_stores_match(t, stores);
      expect_encodings_match(stores, t.vol.dims);
      if (same) {
        EXPECT_EQ(moved, 0u) << "an unchanged partition moved voxels";
        ++unchanged;
      }
      size_t needed_elsewhere = 0;  // upper bound: every needed voxel not at home
      for (int r = 0; r < P; ++r) needed_elsewhere += next[r].voxels();
      EXPECT_LE(moved, needed_elsewhere);
    }
    EXPECT_GE(unchanged, 1) << "the repeated first view must keep its partition";
   }
  }
}

// A user dragging, 1 degree a frame: the next layout keeps every slice whose stored
// lines still hold the module's, so a step moves only the slices whose lines left the
// store (never a whole module), and the stores
// stay exact (a step the stores cover does not exchange: module_exchange.cpp).
TEST(ModuleStore, SmallViewStepsMoveOnlyTheSlicesWhoseLinesLeftTheStore) {
  Truth t = make_truth({40, 34, 30});
  const int margin = 2;
  for (int P : {2, 3})
  for (int start : {10, 60}) {  // z, then x principal: the lines that enter come from the other slabs
    SCOPED_TRACE("P=" + std::to_string(P) + " from azimuth " + std::to_string(start));
    std::vector<HomeSlab> homes = make_homes(t, P);
    for (HomeSlab& h : homes) build_axis_orders(h);
    std::vector<ModuleStore> stores(P);
    size_t moved_steps = 0, whole_modules = 0;
    int changed_steps = 0;
    std::vector<double> orbit = {double(start), double(start)};  // a first frame, then the same view again
    for (int a = start + 1; a <= start + 26; ++a) orbit.push_back(a);
    orbit.push_back(start + 26);
    for (double az : orbit) {
      const auto [f, part] = view_case(t, az, 8, P);
      std::vector<StoreLayout> next;
      bool covered = true;
      for (int r = 0; r < P; ++r) {
        next.push_back(next_layout(stores[r].layout, part.modules[r], part, f, margin));
        covered = covered && covers(stores[r].layout, layout_of(part.modules[r], part, f));
      }
      if (covered) continue;  // as exchange_modules: nothing to move (the engine test checks it moves nothing)
      size_t changed = 0;  // voxels of the slices whose rectangle changed
      for (int r = 0; r < P; ++r) {
        const StoreLayout& was = stores[r].layout;
        for (int k = next[r].k_begin; k < next[r].k_end; ++k) {
          const SliceRect& n = next[r].rects[k - next[r].k_begin];
          const bool kept = was.voxels() && k >= was.k_begin && k < was.k_end &&
                            n.voxels() == was.rects[k - was.k_begin].voxels() && n.i0 == was.rects[k - was.k_begin].i0 &&
                            n.j0 == was.rects[k - was.k_begin].j0;
          if (!kept) changed += n.voxels();
        }
      }
      const bool first = stores[0].layout.voxels() == 0;
      size_t moved = exchange(homes, stores, next);
      expect_stores_match(t, stores);
      expect_encodings_match(stores, t.vol.dims);
      EXPECT_LE(moved, changed) << "only slices that changed move";
      if (!first) {
        moved_steps += moved;
        changed_steps += changed > 0;
        for (int r = 0; r < P; ++r) whole_modules += next[r].voxels();
      }
    }
    EXPECT_GT(changed_steps, 0) << "the orbit must leave the margins somewhere";
    if (start == 60) { EXPECT_GT(moved_steps, 0u) << "leaving them moves voxels"; }
    std::printf("[ exchange ] P=%d: %d of %zu steps changed slices, %zu voxels moved over steps storing %zu\n", P,
                changed_steps, orbit.size() - 1, moved_steps, whole_modules);
    // Over the steps, far less than the modules the steps store (a full rebuild would move about half of them).
    EXPECT_LT(double(moved_steps), 0.1 * double(whole_modules));
  }
}

// An axis's modules reached a part at a time (splice_layout, as the engine moves them ahead of a turn):
// each part moves no more than its own slices' voxels, the stores are exact after every part, and the
// last part leaves the layouts one exchange would have made.
TEST(ModuleStore, AModuleStoreBuiltInPartsEndsAsOneExchangeBuildsIt) {
  Truth t = make_truth({30, 26, 22});
  const int margin = 2;
  for (int P : {1, 2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    std::vector<HomeSlab> homes = make_homes(t, P);
    for (HomeSlab& h : homes) build_axis_orders(h);
    View v;
    v.azimuth = 70;  // x principal: the home slabs are z-slabs, so most voxels come from other ranks
    v.elevation = 10;
    const ViewFactorization f = factorize(image_from_voxel(v, t.vol.dims, t.vol.spacing), t.vol.dims, t.vol.spacing);
    ASSERT_EQ(f.axis_k, 0);
    PartitionOptions o;
    o.ranks = P;
    const Partition part = make_partition("1d", f, o);
    std::vector<ModuleStore> stores(P);
    std::vector<StoreLayout> want;
    for (int q = 0; q < P; ++q) want.push_back(next_layout(stores[q].layout, part.modules[q], part, f, margin));
    int parts = 0;
    for (int k_end = 4;; k_end += 4) {
      std::vector<StoreLayout> next;
      size_t part_voxels = 0;
      for (int q = 0; q < P; ++q) {
        next.push_back(splice_layout(stores[q].layout, want[q], k_end));
        for (int k = k_end - 4; k < k_end; ++k) part_voxels += rect_at(want[q], k).voxels();
        for (int k = k_end; k < f.nk; ++k) ASSERT_EQ(rect_at(next[q], k).voxels(), 0u) << "slice " << k << " too early";
        for (int k = 0; k < std::min(k_end, f.nk); ++k)
          ASSERT_TRUE(same_rect(rect_at(next[q], k), rect_at(want[q], k))) << "slice " << k;
      }
      const size_t moved = exchange(homes, stores, next);
      ++parts;
      expect_stores_match(t, stores);
      EXPECT_LE(moved, part_voxels) << "a part moves its own slices only";
      if (P > 1 && part_voxels > 0) { EXPECT_GT(moved, 0u) << "x slices of z-slabs come from other ranks"; }
      if (k_end >= f.nk) break;
    }
    EXPECT_GE(parts, 7);
    for (int q = 0; q < P; ++q) {
      for (int k = 0; k < f.nk; ++k) EXPECT_TRUE(same_rect(rect_at(stores[q].layout, k), rect_at(want[q], k)));
      EXPECT_EQ(stores[q].layout.voxels(), want[q].voxels());
      EXPECT_TRUE(covers(stores[q].layout, layout_of(part.modules[q], part, f))) << "rank " << q;
    }
  }
  // A store of the same axes keeps its own rectangles from k_end on; one of other axes keeps none.
  StoreLayout before, after;
  before.axis_k = after.axis_k = 0, before.axis_i = after.axis_i = 1, before.axis_j = after.axis_j = 2;
  before.k_begin = 0, before.k_end = 10, before.rects.assign(10, SliceRect{0, 5, 0, 5});
  after.k_begin = 2, after.k_end = 12, after.rects.assign(10, SliceRect{1, 6, 2, 7});
  const StoreLayout s = splice_layout(before, after, 6);
  EXPECT_EQ(s.k_begin, 2);  // slices 0 and 1 are below k_end: after's, which stores nothing there
  EXPECT_EQ(s.k_end, 10);
  EXPECT_TRUE(same_rect(rect_at(s, 5), SliceRect{1, 6, 2, 7}));
  EXPECT_TRUE(same_rect(rect_at(s, 6), SliceRect{0, 5, 0, 5}));
  before.axis_k = 2, before.axis_i = 0, before.axis_j = 1;
  const StoreLayout other = splice_layout(before, after, 6);
  EXPECT_EQ(other.k_begin, 2);
  EXPECT_EQ(other.k_end, 6);
}

// A store grown by what it held (grown_layout, a budget with room): over an orbit it keeps every line
// it stored, so it covers every view seen, and the stores stay exact; its second pass moves nothing.
TEST(ModuleStore, GrownStoresCoverEveryViewSeenAndStayExact) {
  Truth t = make_truth({40, 34, 30});
  const int margin = 2;
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    std::vector<HomeSlab> homes = make_homes(t, P);
    for (HomeSlab& h : homes) build_axis_orders(h);
    std::vector<ModuleStore> stores(P);
    std::vector<StoreLayout> seen(size_t(P) * 6);  // rank r, view n of the first pass: r * 6 + n, its needs
    size_t moved_second = 0;
    int steps_first = 0;
    for (int pass = 0; pass < 2; ++pass)
      for (int az = 4; az <= 24; az += 4) {
        const auto [f, part] = view_case(t, az, 8, P);
        std::vector<StoreLayout> next;
        bool covered = true;
        for (int r = 0; r < P; ++r) {
          const StoreLayout need = layout_of(part.modules[r], part, f);
          if (pass == 0) seen[r * 6 + (az - 4) / 4] = need;
          covered = covered && covers(stores[r].layout, need);
          next.push_back(next_layout(stores[r].layout, part.modules[r], part, f, margin));
          const StoreLayout g = grown_layout(stores[r].layout, next[r]);
          EXPECT_TRUE(covers(g, next[r])) << "a grown layout holds the next one";
          EXPECT_TRUE(covers(g, stores[r].layout)) << "and what was stored";
          next[r] = g;
        }
        if (covered) continue;
        const size_t moved = exchange(homes, stores, next);
        expect_stores_match(t, stores);
        expect_encodings_match(stores, t.vol.dims);
        if (pass == 0) steps_first += stores[0].layout.voxels() > 0;
        else moved_second += moved;
      }
    for (int r = 0; r < P; ++r)
      for (int n = 0; n < 6; ++n) EXPECT_TRUE(covers(stores[r].layout, seen[r * 6 + n])) << "rank " << r << " view " << n;
    EXPECT_GT(steps_first, 1) << "the first pass must leave the margins";
    EXPECT_EQ(moved_second, 0u) << "the second pass finds every view stored";
  }
  // Nothing stored, or stored along another principal axis: the next layout itself.
  StoreLayout a;
  a.axis_k = 2, a.k_begin = 0, a.k_end = 2, a.rects = {{0, 4, 1, 3}, {0, 4, 3, 5}};
  StoreLayout b = a;
  b.axis_k = 0, b.axis_i = 1, b.axis_j = 2;
  EXPECT_EQ(grown_layout(StoreLayout{}, a), a);
  EXPECT_EQ(grown_layout(b, a), a);
  // Slices outside the next layout's keep their rectangles; shared slices take the smallest holding both.
  StoreLayout c = a;
  c.k_begin = 1, c.k_end = 3, c.rects = {{0, 4, 4, 7}, {0, 4, 0, 2}};
  const StoreLayout g = grown_layout(a, c);
  ASSERT_EQ(g.k_begin, 0);
  ASSERT_EQ(g.k_end, 3);
  EXPECT_TRUE(same_rect(g.rects[0], SliceRect{0, 4, 1, 3}));
  EXPECT_TRUE(same_rect(g.rects[1], SliceRect{0, 4, 3, 7}));
  EXPECT_TRUE(same_rect(g.rects[2], SliceRect{0, 4, 0, 2}));
}

// The engine keeps one store per principal axis (Engine::AxisModules): over two passes of an orbit in
// 10-degree steps, each axis's store is laid out again from its own previous layout at every turn back to
// it, seen from either side; every exchange leaves exact stores, summaries and encodings that cover the
// modules.
TEST(ModuleStore, StoresPerPrincipalAxisStayExactOverTenDegreeTurns) {
  Truth t = make_truth({48, 44, 48}, {1, 1, 2});
  const int margin = 12;
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    std::vector<HomeSlab> homes = make_homes(t, P);
    for (HomeSlab& h : homes) build_axis_orders(h);
    std::vector<std::vector<ModuleStore>> stores(3, std::vector<ModuleStore>(P));
    int exchanges = 0;
    for (int pass = 0; pass < 2; ++pass)
      for (int az = 0; az < 360; az += 10) {
        SCOPED_TRACE("azimuth " + std::to_string(az));
        const auto [f, part] = view_case(t, az, 12, P);
        std::vector<ModuleStore>& axis = stores[f.axis_k];
        std::vector<StoreLayout> next;
        bool covered = true;
        for (int r = 0; r < P; ++r) {
          next.push_back(next_layout(axis[r].layout, part.modules[r], part, f, margin));
          covered = covered && covers(axis[r].layout, layout_of(part.modules[r], part, f));
        }
        if (covered) continue;
        exchange(homes, axis, next);
        ++exchanges;
        expect_stores_match(t, axis);
        expect_encodings_match(axis, t.vol.dims);
        for (int r = 0; r < P; ++r) EXPECT_TRUE(covers(axis[r].layout, layout_of(part.modules[r], part, f)));
      }
    EXPECT_GT(exchanges, 4) << "the orbit must leave the stores";
  }
}

}  // namespace
}  // namespace sw
