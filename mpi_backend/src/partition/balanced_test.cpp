// balanced_test.cpp: work-balanced cuts equalize non-transparent voxels where raw counts do not.
#include <gtest/gtest.h>

#include <algorithm>

#include "partition/column_cost.h"
#include "partition/cut_frame.h"
#include "partition/metrics.h"
#include "partition/partition.h"
#include "partition/testing.h"

namespace sw {
namespace {

// An off-centre ball in a 64^3 volume: most of the work sits in a few columns.
CostProjections ball(std::array<int, 3> d, double cx, double cy, double cz, double r) {
  std::vector<uint8_t> m(size_t(d[0]) * d[1] * d[2], 0);
  for (int z = 0; z < d[2]; ++z)
    for (int y = 0; y < d[1]; ++y)
      for (int x = 0; x < d[0]; ++x) {
        double dx = x - cx, dy = y - cy, dz = z - cz;
        m[(size_t(z) * d[1] + y) * d[0] + x] = dx * dx + dy * dy + dz * dz < r * r;
      }
  return cost_projections(m, d);
}

double nt_imbalance(const Partition& p) {
  int64_t mx = 0, tot = 0;
  for (const Module& m : p.modules) {
    mx = std::max(mx, m.nontransparent_count);
    tot += m.nontransparent_count;
  }
  return tot ? double(mx) * p.ranks() / tot : 1.0;
}

TEST(Balanced, EqualizesNonTransparentVoxels) {
  std::array<int, 3> d{64, 64, 64};
  CostProjections proj = ball(d, 20, 40, 30, 14);
  View v;
  v.azimuth = 20;
  v.elevation = 15;
  ViewFactorization f = test::view_factorization(v, d, Vec3{1, 1, 1});
  for (int P : {2, 4, 8, 16}) {
    PartitionOptions o;
    o.ranks = P;
    o.cost = &proj;
    Partition raw = make_partition("1d", f, o), bal = make_partition("1d-balanced", f, o);
    EXPECT_GT(nt_imbalance(raw), 1.5) << "P " << P << ": raw-count strips split the ball unevenly";
    EXPECT_LT(nt_imbalance(bal), nt_imbalance(raw)) << "P " << P;
    if (P <= 4) EXPECT_LT(nt_imbalance(bal), 1.1) << "P " << P;
    // In general only as even as whole columns allow: within one column's cost of the mean.
    CutFrame fr = make_cut_frame(f, bal.cut_axis);
    std::vector<int64_t> col = column_costs(fr, column_cost_for(f, bal.cut_axis, &proj), Range{0, fr.nk});
    int64_t widest = *std::max_element(col.begin(), col.end());
    for (const Module& m : bal.modules) EXPECT_LE(m.nontransparent_count, double(proj.total) / P + widest);
    Partition raw2 = make_partition("2d", f, o), bal2 = make_partition("2d-balanced", f, o);
    EXPECT_LE(nt_imbalance(bal2), nt_imbalance(raw2) + 1e-9) << "P " << P;
  }
}

TEST(Balanced, UniformCostGivesThePapersCuts) {
  ViewFactorization f = test::sheared_factorization(40, 30, 50, 0.7, -0.2);
  for (int P : {1, 3, 8, 33}) {
    PartitionOptions o;
    o.ranks = P;
    o.cut_axis = CutAxis::u;
    Partition a = make_partition("1d", f, o), b = make_partition("1d-balanced", f, o);
    Partition c = make_partition("2d", f, o), e = make_partition("2d-balanced", f, o);
    for (int r = 0; r < P; ++r) {
      EXPECT_EQ(a.modules[r].strip, b.modules[r].strip) << "P " << P << " rank " << r;
      EXPECT_EQ(c.modules[r].strip, e.modules[r].strip);
      EXPECT_EQ(c.modules[r].slices, e.modules[r].slices);
    }
  }
}

TEST(Balanced, TransparentVolumeFallsBackToVoxelCounts) {
  std::array<int, 3> d{20, 24, 28};
  std::vector<uint8_t> none(size_t(20) * 24 * 28, 0);
  CostProjections proj = cost_projections(none, d);
  View v;
  v.azimuth = 40;
  v.elevation = -20;
  ViewFactorization f = test::view_factorization(v, d, Vec3{1, 1, 1});
  PartitionOptions o;
  o.ranks = 5;
  o.cost = &proj;
  Partition a = make_partition("1d", f, o), b = make_partition("1d-balanced", f, o);
  for (int r = 0; r < 5; ++r) EXPECT_EQ(a.modules[r].strip, b.modules[r].strip);
}

}  // namespace
}  // namespace sw

namespace sw {
namespace {

TEST(Balanced, ShareCutsGiveEachPartItsShareAndEqualSharesAreEqualCuts) {
  std::vector<int64_t> w(97);
  for (size_t n = 0; n < w.size(); ++n) w[n] = (n * 37) % 11 + (n > 60 ? 20 : 0);  // uneven weights
  int64_t total = 0;
  for (int64_t x : w) total += x;
  for (int parts : {2, 3, 5}) {
    std::vector<double> equal(parts, 1.0 / parts);
    EXPECT_EQ(share_cuts(w, equal), equal_cuts(w, parts)) << parts << " equal shares";
  }
  const std::vector<double> shares = {0.2, 0.5, 0.3};
  std::vector<int> b = share_cuts(w, shares);
  ASSERT_EQ(b.size(), 4u);
  EXPECT_EQ(b.front(), 0);
  EXPECT_EQ(b.back(), 97);
  int64_t max_item = *std::max_element(w.begin(), w.end());
  for (int p = 0; p < 3; ++p) {
    int64_t part = 0;
    for (int n = b[p]; n < b[p + 1]; ++n) part += w[n];
    EXPECT_NEAR(double(part), shares[p] * total, double(max_item)) << "part " << p;
  }
  EXPECT_THROW(share_cuts(w, {0.5, 0.0, 0.5}), std::invalid_argument);
}

}  // namespace
}  // namespace sw
