// partition_test.cpp: properties every method must have, over random views, dims and rank counts.
//
// For each partition the checks replay the serial renderer's footprint
// independently of the partition code: every (intermediate pixel, slice) sample
// must be computed by a module that reads both of its bilinear taps, every
// final pixel by one owner that computed both intermediate pixels it reads
// (or they are pixels no slice touches), every voxel owned exactly once.
#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <random>
#include <string>

#include "partition/column_cost.h"
#include "partition/cut_frame.h"
#include "partition/metrics.h"
#include "partition/partition.h"
#include "partition/testing.h"
#include "partition/time_cost.h"
#include "partition/view_work.h"

namespace sw {
namespace {

bool is_strip_method(const Partition& p) {
  return p.compositing == Compositing::merge || p.compositing == Compositing::over_then_merge;
}

// Slice k's pixel u along the cut axis is computed by module m (the rule each method documents).
bool computes(const Partition& p, const CutFrame& fr, const Module& m, int first_block, int u, int k) {
  if (m.empty || !m.slices.contains(k)) return false;
  if (p.compositing == Compositing::binary_swap) return true;  // slice: every pixel of its slices
  if (p.compositing == Compositing::over) {                    // volume: lower tap in the block
    Range own = m.owned_at(k);
    int lo = own.lo - (m.rank == first_block ? 1 : 0);
    int tap = u - fr.io[k] - 1;
    return tap >= lo && tap < own.hi;
  }
  return u >= m.strip.lo && u < m.strip.hi + 1;  // strips: owned columns plus the one above
}

// The lines pixel u of slice k reads: taps u-io-1 and u-io inside [0, n_cut).
std::vector<int> taps(const CutFrame& fr, int u, int k) {
  std::vector<int> t;
  for (int l : {u - fr.io[k] - 1, u - fr.io[k]})
    if (l >= 0 && l < fr.n_cut) t.push_back(l);
  return t;
}

// True when no slice contributes to intermediate column q (a pixel that stays transparent).
bool untouched(const CutFrame& fr, int q) {
  for (int k = 0; k < fr.nk; ++k)
    if (!taps(fr, q, k).empty()) return false;
  return true;
}

void check_partition(const Partition& p, const ViewFactorization& f, const ColumnCost& cost, int width, int height) {
  const CutFrame fr = make_cut_frame(f, p.cut_axis);
  const int P = p.ranks();
  ASSERT_GE(P, 1);
  for (int r = 0; r < P; ++r) ASSERT_EQ(p.modules[r].rank, r);
  EXPECT_EQ(p.grid.rows * p.grid.cols, P);

  // Every voxel line of every slice owned exactly once; owned within needed.
  int64_t voxels = 0, nt = 0, cost_total = 0;
  for (const Module& m : p.modules) {
    voxels += m.voxel_count;
    nt += m.nontransparent_count;
    ASSERT_EQ(m.needed.size(), size_t(m.slices.size()));
    ASSERT_EQ(m.owned.size(), size_t(m.slices.size()));
    if (m.empty) {
      EXPECT_EQ(m.voxel_count, 0);
      EXPECT_EQ(m.region_u.size() * m.region_v.size(), 0) << "empty modules compute nothing";
    }
  }
  for (int k = 0; k < fr.nk; ++k) {
    cost_total += cost.sum(k, Range{0, fr.n_cut});
    std::vector<int> owners(fr.n_cut, 0);
    for (const Module& m : p.modules) {
      Range own = m.owned_at(k), need = m.needed_at(k);
      for (int l = own.lo; l < own.hi; ++l) ++owners[l];
      if (!own.empty()) {
        EXPECT_TRUE(need.lo <= own.lo && own.hi <= need.hi) << "owned inside needed, k=" << k;
      }
    }
    for (int l = 0; l < fr.n_cut; ++l) ASSERT_EQ(owners[l], 1) << "slice " << k << " line " << l;
  }
  EXPECT_EQ(voxels, int64_t(f.ni) * f.nj * f.nk);
  EXPECT_EQ(nt, cost_total);

  // Strips (merge methods, 2d columns) tile the intermediate image along the cut axis.
  if (is_strip_method(p)) {
    std::map<int, Range> cols;  // strip of each grid column
    for (const Module& m : p.modules) {
      if (cols.count(m.col)) {
        EXPECT_EQ(cols[m.col], m.strip) << "one strip per grid column";
      }
      cols[m.col] = m.strip;
    }
    ASSERT_EQ(int(cols.size()), p.grid.cols);
    int at = 0;
    for (auto& c : cols) {
      EXPECT_EQ(c.second.lo, at) << "strips are disjoint and leave no gap";
      EXPECT_GE(c.second.hi, c.second.lo);
      at = c.second.hi;
    }
    EXPECT_EQ(at, fr.extent) << "strips cover the intermediate image";
    // Ownership rule: line l of slice k belongs to the strip holding column l + io(k).
    for (const Module& m : p.modules)
      for (int k = m.slices.lo; k < m.slices.hi; ++k) {
        Range own = m.owned_at(k);
        for (int l = own.lo; l < own.hi; ++l) ASSERT_TRUE(m.strip.contains(fr.column_of(k, l)));
      }
  }

  // Every (pixel, slice) sample: computed by the right number of modules, each reading its taps.
  int first_block = -1;
  for (const Module& m : p.modules)
    if (!m.empty && first_block < 0) first_block = m.rank;
  for (int k = 0; k < fr.nk; ++k) {
    Range foot = fr.footprint(k), other = fr.other_footprint(k);
    for (int u = foot.lo; u < foot.hi; ++u) {
      std::vector<int> t = taps(fr, u, k);
      if (t.empty()) continue;
      int n_computing = 0;
      for (const Module& m : p.modules) {
        if (!computes(p, fr, m, first_block, u, k)) continue;
        ++n_computing;
        Range need = m.needed_at(k);
        for (int l : t) ASSERT_TRUE(need.contains(l)) << p.method << " rank " << m.rank << " u " << u << " k " << k;
        Range cut = p.cut_axis == CutAxis::u ? m.region_u : m.region_v;
        Range across = p.cut_axis == CutAxis::u ? m.region_v : m.region_u;
        ASSERT_TRUE(cut.contains(u)) << p.method << " rank " << m.rank << " region misses u " << u;
        ASSERT_TRUE(across.lo <= other.lo && other.hi <= across.hi) << "region misses rows of slice " << k;
      }
      if (p.compositing == Compositing::over || p.compositing == Compositing::binary_swap) {
        ASSERT_EQ(n_computing, 1) << p.method << ": each sample exactly once, u " << u << " k " << k;
      } else {
        ASSERT_GE(n_computing, 1) << p.method << ": sample computed, u " << u << " k " << k;
      }
    }
  }

  // `over` order: along each pixel column, front to back, the modules met have non-decreasing order.
  if (p.compositing != Compositing::merge) {
    for (int u = 0; u < fr.extent; ++u) {
      std::map<int, int> last;  // group (grid column or 0) -> last order seen
      for (int n = 0; n < fr.nk; ++n) {
        int k = f.slice_at(n);
        if (taps(fr, u, k).empty()) continue;
        for (const Module& m : p.modules) {
          if (!computes(p, fr, m, first_block, u, k)) continue;
          int g = p.compositing == Compositing::over_then_merge ? m.col : 0;
          if (last.count(g)) {
            ASSERT_GE(m.front_to_back_order, last[g]) << p.method << " u " << u << " k " << k;
          }
          last[g] = m.front_to_back_order;
        }
      }
    }
  }

  // Final pixels: one owner each; strip owners computed both intermediate pixels they read.
  std::vector<int> owner = final_owner_map(p, f, width, height);
  const Affine2 ifi = f.image_from_intermediate.inverse();
  bool any_busy = false;
  for (const Module& m : p.modules) any_busy = any_busy || !m.empty;
  for (int r = 0; r < height; ++r)
    for (int c = 0; c < width; ++c) {
      int o = owner[size_t(r) * width + c];
      ASSERT_GE(o, 0) << "final pixel (" << c << ", " << r << ") has no owner";
      ASSERT_EQ(o, final_owner(p, f, c, r));
      const Module& m = p.modules[o];
      ASSERT_TRUE(m.owns_final);
      if (any_busy) {
        ASSERT_FALSE(m.empty) << "an empty module owns final pixels";
      }
      if (!is_strip_method(p)) continue;
      double uu, vv;
      ifi.apply(c + 0.5, r + 0.5, &uu, &vv);
      int q = static_cast<int>(std::floor(p.cut_axis == CutAxis::u ? uu : vv));
      for (int x : {q, q + 1}) {
        if (x < 0 || x >= fr.extent) continue;
        bool computed = x >= m.strip.lo && x < m.strip.hi + 1;
        ASSERT_TRUE(computed || untouched(fr, x)) << p.method << " final (" << c << "," << r << ") reads column " << x;
      }
    }
}

// The balanced cuts on the time model (a cost to balance): their slowest predicted module is no slower
// than with the paper's cuts or the non-transparent-count cuts, strip by strip (2d: slab by slab in each strip).
// With a ViewWork the slabs behind the front one are costed without early termination, which the greedy
// slab cuts do not optimize exactly: then only the strips are compared.
void check_time_balance(const Partition& p, const ViewFactorization& f, const ColumnCost& cost, const ViewWork* work) {
  const CutFrame fr = make_cut_frame(f, p.cut_axis);
  const StripTime t(fr, cost, work && work->fits(f) ? work : nullptr, calibrated_time_model(PartitionOptions{}.samples));
  auto slowest = [&](const std::vector<int>& b, Range strip, bool slabs) {
    double worst = 0;
    for (size_t n = 0; n + 1 < b.size(); ++n)
      worst = std::max(worst, slabs ? t.ns(strip, Range{b[n], b[n + 1]}, true)
                                    : t.ns(Range{b[n], b[n + 1]}, Range{0, fr.nk}, true));
    return worst;
  };
  const double tol = 1 + 1e-6;
  if (p.method == "1d-balanced") {
    std::vector<int> got;
    for (const Module& m : p.modules) got.push_back(m.strip.lo);
    got.push_back(fr.extent);
    const double mine = slowest(got, {}, false);
    EXPECT_LE(mine, tol * slowest(equal_cuts(column_voxels(fr, Range{0, fr.nk}), p.ranks()), {}, false));
    EXPECT_LE(mine, tol * slowest(equal_cuts(column_costs(fr, cost, Range{0, fr.nk}), p.ranks()), {}, false));
  } else if (!work) {
    for (int j = 0; j < p.grid.cols; ++j) {
      const Range strip = p.modules[j].strip;
      std::vector<int> got;
      for (int i = 0; i < p.grid.rows; ++i) got.push_back(p.modules[i * p.grid.cols + j].slices.lo);
      got.push_back(fr.nk);
      std::vector<int64_t> raw(fr.nk), nt(fr.nk);
      for (int k = 0; k < fr.nk; ++k) {
        raw[k] = int64_t(fr.owned_lines(k, strip).size()) * fr.n_other;
        nt[k] = cost.sum(k, fr.owned_lines(k, strip));
      }
      const double mine = slowest(got, strip, true);
      EXPECT_LE(mine, tol * slowest(equal_cuts(raw, p.grid.rows), strip, true)) << "strip " << j;
      EXPECT_LE(mine, tol * slowest(equal_cuts(nt, p.grid.rows), strip, true)) << "strip " << j;
    }
  }
}

void check_balance(const Partition& p, const ViewFactorization& f, const ColumnCost& cost, bool timed = false,
                   const ViewWork* work = nullptr) {
  const CutFrame fr = make_cut_frame(f, p.cut_axis);
  if (timed && p.method.find("balanced") != std::string::npos) return check_time_balance(p, f, cost, work);
  if (p.method == "1d" || p.method == "1d-balanced") {
    bool bal = p.method == "1d-balanced";
    std::vector<int64_t> col = bal ? column_costs(fr, cost, Range{0, fr.nk}) : column_voxels(fr, Range{0, fr.nk});
    int64_t total = 0, widest = 0;
    for (int64_t c : col) {
      total += c;
      widest = std::max(widest, c);
    }
    for (const Module& m : p.modules) {
      double got = double(bal ? m.nontransparent_count : m.voxel_count);
      EXPECT_LE(std::fabs(got - double(total) / p.ranks()), double(widest) + 1e-9)
          << p.method << " rank " << m.rank << ": equal within one column";
    }
  }
  if (p.method == "2d" || p.method == "2d-balanced") {
    bool bal = p.method == "2d-balanced";
    for (int j = 0; j < p.grid.cols; ++j) {
      int64_t total = 0, widest = 0;
      Range strip = p.modules[j].strip;
      for (int k = 0; k < fr.nk; ++k) {
        Range own = fr.owned_lines(k, strip);
        int64_t c = bal ? cost.sum(k, own) : int64_t(own.size()) * fr.n_other;
        total += c;
        widest = std::max(widest, c);
      }
      for (const Module& m : p.modules) {
        if (m.col != j) continue;
        double got = double(bal ? m.nontransparent_count : m.voxel_count);
        EXPECT_LE(std::fabs(got - double(total) / p.grid.rows), double(widest) + 1e-9)
            << p.method << " slab (" << m.row << "," << j << "): equal within one slice of the strip";
      }
    }
  }
}

// A random non-transparent mask: a few balls, so costs vary across the volume.
std::vector<uint8_t> random_mask(std::array<int, 3> d, std::mt19937& rng) {
  std::vector<uint8_t> m(size_t(d[0]) * d[1] * d[2], 0);
  std::uniform_real_distribution<double> U(0, 1);
  for (int b = 0; b < 3; ++b) {
    double cx = U(rng) * d[0], cy = U(rng) * d[1], cz = U(rng) * d[2];
    double rad = (0.1 + 0.3 * U(rng)) * std::max({d[0], d[1], d[2]});
    for (int z = 0; z < d[2]; ++z)
      for (int y = 0; y < d[1]; ++y)
        for (int x = 0; x < d[0]; ++x) {
          double dx = x - cx, dy = y - cy, dz = z - cz;
          if (dx * dx + dy * dy + dz * dz < rad * rad) m[(size_t(z) * d[1] + y) * d[0] + x] = 1;
        }
  }
  return m;
}

TEST(Partition, EveryMethodAtStyleRankCounts) {
  // Habit 7: every method at P = 1, 2, 3, 5, 8, two views, one non-cubic volume.
  std::array<int, 3> dims{23, 17, 11};
  Vec3 spacing{1, 1.3, 2};
  std::mt19937 rng(7);
  std::vector<uint8_t> mask = random_mask(dims, rng);
  CostProjections proj = cost_projections(mask, dims);
  for (double az : {30.0, -125.0}) {
    View v;
    v.azimuth = az;
    v.elevation = 20;
    v.width = v.height = 96;
    ViewFactorization f = test::view_factorization(v, dims, spacing);
    for (const std::string& method : partition_method_names())
      for (int P : {1, 2, 3, 5, 8}) {
        SCOPED_TRACE(method + " P=" + std::to_string(P) + " az=" + std::to_string(az));
        PartitionOptions o;
        o.ranks = P;
        o.cost = &proj;
        Partition p = make_partition(method, f, o);
        ColumnCost cost = column_cost_for(f, p.cut_axis, &proj);
        check_partition(p, f, cost, v.width, v.height);
        check_balance(p, f, cost, proj.total > 0);
      }
  }
}

TEST(Partition, RandomViewsDimsAndRankCounts) {
  std::mt19937 rng(20240611);
  std::uniform_int_distribution<int> dim(1, 36), ranks(1, 64);
  std::uniform_real_distribution<double> sp(0.4, 2.5), U(0, 1);
  std::mt19937 work_rng(17);
  const std::vector<std::string> methods = partition_method_names();
  for (int trial = 0; trial < 300; ++trial) {
    std::array<int, 3> dims{dim(rng), dim(rng), dim(rng)};
    if (trial == 0) dims = {1, 1, 1};
    if (trial == 1) dims = {3, 2, 4};  // n < P for most P
    Vec3 spacing{sp(rng), sp(rng), sp(rng)};
    View v = test::random_view(rng);
    ViewFactorization f = test::view_factorization(v, dims, spacing);
    int P = trial < 10 ? 64 - trial : ranks(rng);
    std::vector<uint8_t> mask = random_mask(dims, rng);
    CostProjections proj = cost_projections(mask, dims);
    bool with_cost = U(rng) < 0.7;
    // Half of them with the view's work tables (classes = the mask, opacity 0.4: rays end after a few voxels).
    const std::vector<uint16_t> classes(mask.begin(), mask.end());
    const ViewWork work = estimate_view_work(classes.data(), dims, {0.0f, 0.4f}, f, 0.95f, 0.0f);
    PartitionOptions o;
    o.ranks = P;
    o.cost = with_cost ? &proj : nullptr;
    o.work = work_rng() % 2 ? &work : nullptr;  // its own generator: the trials' draws stay as they were
    if (U(rng) < 0.3) o.cut_axis = U(rng) < 0.5 ? CutAxis::u : CutAxis::v;
    for (const std::string& method : methods) {
      SCOPED_TRACE("trial " + std::to_string(trial) + " " + method + " P=" + std::to_string(P) + " dims " +
                   std::to_string(dims[0]) + "x" + std::to_string(dims[1]) + "x" + std::to_string(dims[2]));
      Partition p = make_partition(method, f, o);
      ColumnCost cost = column_cost_for(f, p.cut_axis, o.cost);
      check_partition(p, f, cost, v.width, v.height);
      check_balance(p, f, cost, with_cost && proj.total > 0, o.work);
      if (HasFatalFailure()) return;
    }
  }
}

TEST(Partition, RandomGrids) {
  std::mt19937 rng(99);
  for (int trial = 0; trial < 30; ++trial) {
    std::array<int, 3> dims{5 + trial, 40 - trial, 9 + trial % 7};
    View v = test::random_view(rng);
    ViewFactorization f = test::view_factorization(v, dims, Vec3{1, 1, 1});
    for (Grid g : {Grid{1, 6}, Grid{6, 1}, Grid{2, 3}, Grid{3, 2}, Grid{4, 4}, Grid{8, 2}}) {
      SCOPED_TRACE("trial " + std::to_string(trial) + " grid " + std::to_string(g.rows) + "x" + std::to_string(g.cols));
      PartitionOptions o;
      o.ranks = g.rows * g.cols;
      o.grid = g;
      for (const char* method : {"2d", "2d-balanced"}) {
        Partition p = make_partition(method, f, o);
        EXPECT_EQ(p.grid.rows, g.rows);
        EXPECT_EQ(p.grid.cols, g.cols);
        ColumnCost cost = column_cost_for(f, p.cut_axis, nullptr);
        check_partition(p, f, cost, v.width, v.height);
        check_balance(p, f, cost);
      }
    }
  }
}

// The general cases the paper leaves out: non-cubic volumes, anisotropic spacing, shear in both directions.
TEST(Partition, NonCubicAnisotropicBothShears) {
  struct Case {
    std::array<int, 3> dims;
    Vec3 spacing;
  };
  for (Case c : {Case{{256, 256, 109}, {1, 1, 1.54}}, Case{{256, 256, 128}, {1, 1, 1}}, Case{{256, 256, 109}, {1, 1, 2}}}) {
    View v;
    v.azimuth = 25;
    v.elevation = 30;
    v.width = v.height = 128;
    ViewFactorization f = test::view_factorization(v, c.dims, c.spacing);
    ASSERT_NE(f.shear_i, 0.0);
    ASSERT_NE(f.shear_j, 0.0);
    for (const char* method : {"sheared", "1d", "2d", "volume"})
      for (CutAxis axis : {CutAxis::u, CutAxis::v})
        for (int P : {4, 16, 32}) {
          SCOPED_TRACE(std::string(method) + " P=" + std::to_string(P) + " axis " + cut_axis_name(axis) + " nk " +
                       std::to_string(f.nk));
          PartitionOptions o;
          o.ranks = P;
          o.cut_axis = axis;
          Partition p = make_partition(method, f, o);
          EXPECT_EQ(p.cut_axis, axis);
          ColumnCost cost = column_cost_for(f, axis, nullptr);
          check_balance(p, f, cost);
          // Strip tiling and voxel conservation (the full footprint check is in the random tests).
          int64_t total = 0;
          for (const Module& m : p.modules) total += m.voxel_count;
          EXPECT_EQ(total, int64_t(256) * 256 * c.dims[2]);
        }
  }
}

TEST(Partition, DefaultCutAxisIsLargerShearTieV) {
  ViewFactorization f = test::sheared_factorization(20, 20, 20, 0.5, -0.25);
  EXPECT_EQ(default_cut_axis(f), CutAxis::u);
  f = test::sheared_factorization(20, 20, 20, 0.25, -0.5);
  EXPECT_EQ(default_cut_axis(f), CutAxis::v);
  f = test::sheared_factorization(20, 20, 20, 0.5, -0.5);
  EXPECT_EQ(default_cut_axis(f), CutAxis::v);
  PartitionOptions o;
  o.ranks = 4;
  Partition p = make_partition("1d", f, o);
  EXPECT_EQ(p.cut_axis, CutAxis::v);
  EXPECT_DOUBLE_EQ(p.tan_theta, 0.5);
}

TEST(Partition, MoreRanksThanColumnsGivesEmptyModulesThatCostNothing) {
  ViewFactorization f = test::sheared_factorization(3, 4, 2, 0.5, 0.0);
  PartitionOptions o;
  o.ranks = 64;
  o.cut_axis = CutAxis::u;
  for (const std::string& method : partition_method_names()) {
    SCOPED_TRACE(method);
    Partition p = make_partition(method, f, o);
    int empty = 0;
    for (const Module& m : p.modules) {
      if (!m.empty) continue;
      ++empty;
      EXPECT_EQ(m.voxel_count, 0);
      EXPECT_EQ(m.nontransparent_count, 0);
      EXPECT_EQ(m.region_u.size(), 0);
      EXPECT_FALSE(m.owns_final);
      for (const Range& r : m.needed) EXPECT_TRUE(r.empty());
    }
    EXPECT_GE(empty, 64 - f.inter_width * 2) << "most of 64 ranks get nothing";
    check_partition(p, f, column_cost_for(f, p.cut_axis, nullptr), 8, 8);
  }
}

TEST(Partition, SingleVoxelVolume) {
  for (int P : {1, 2, 7, 64}) {
    ViewFactorization f = test::sheared_factorization(1, 1, 1, 0.0, 0.0);
    PartitionOptions o;
    o.ranks = P;
    for (const std::string& method : partition_method_names()) {
      SCOPED_TRACE(method + " P=" + std::to_string(P));
      Partition p = make_partition(method, f, o);
      int busy = 0;
      for (const Module& m : p.modules) busy += m.empty ? 0 : 1;
      // sheared cuts the 2-column image in equal widths: the second strip computes the halo column.
      EXPECT_EQ(busy, method == "sheared" && P > 1 ? 2 : 1) << "one voxel, one busy module";
      check_partition(p, f, column_cost_for(f, p.cut_axis, nullptr), 4, 4);
    }
  }
}

TEST(Partition, VolumeOrderFollowsShearAndFront) {
  // Blocks are visited in increasing p when shear > 0 and the front is high k, or shear < 0 and the front is low k.
  for (double s : {0.6, -0.6})
    for (bool front_high : {true, false}) {
      ViewFactorization f = test::sheared_factorization(30, 5, 20, s, 0.0, front_high);
      PartitionOptions o;
      o.ranks = 4;
      o.cut_axis = CutAxis::u;
      Partition p = make_partition("volume", f, o);
      bool increasing = (s > 0) == front_high;
      for (const Module& m : p.modules) EXPECT_EQ(m.front_to_back_order, increasing ? m.rank : 3 - m.rank);
      check_partition(p, f, column_cost_for(f, CutAxis::u, nullptr), 40, 30);
    }
}

TEST(Partition, SliceAndSlabOrderFollowFront) {
  for (bool front_high : {true, false}) {
    ViewFactorization f = test::sheared_factorization(12, 10, 16, 0.3, 0.2, front_high);
    PartitionOptions o;
    o.ranks = 4;
    Partition s = make_partition("slice", f, o);
    for (const Module& m : s.modules) EXPECT_EQ(m.front_to_back_order, front_high ? 3 - m.row : m.row);
    o.grid = Grid{2, 2};
    Partition g = make_partition("2d", f, o);
    for (const Module& m : g.modules) {
      EXPECT_EQ(m.front_to_back_order, front_high ? 1 - m.row : m.row);
      EXPECT_EQ(m.owns_final, m.row == 1) << "the paper's P_{Pv-1,j} holds the column's final pixels";
    }
  }
}

}  // namespace
}  // namespace sw
