// balanced_test.cpp: work-balanced cuts equalize non-transparent voxels where raw counts do not.
#include <gtest/gtest.h>

#include <algorithm>

#include "partition/column_cost.h"
#include "partition/cut_frame.h"
#include "partition/metrics.h"
#include "partition/partition.h"
#include "partition/testing.h"
#include "partition/methods.h"
#include "partition/view_work.h"

namespace sw {
namespace {

// An off-centre ball in 64^3 (n = 64, sqrt(n) = 8): most of the work sits in a few columns, and
// with early termination in its front half; its projections, a view and that view's work tables.
struct OffCentreBall {
  std::array<int, 3> d{64, 64, 64};
  std::vector<uint16_t> cls;
  CostProjections proj;
  ViewFactorization f;
  ViewWork work;

  OffCentreBall() : cls(size_t(64) * 64 * 64, 0) {
    for (int z = 0; z < 64; ++z)
      for (int y = 0; y < 64; ++y)
        for (int x = 0; x < 64; ++x) {
          double dx = x - 20, dy = y - 40, dz = z - 30;
          cls[(size_t(z) * 64 + y) * 64 + x] = dx * dx + dy * dy + dz * dz < 14 * 14;
        }
    proj = cost_projections(std::vector<uint8_t>(cls.begin(), cls.end()), d);
    View v;
    v.azimuth = 20;
    v.elevation = 15;
    f = test::view_factorization(v, d, Vec3{1, 1, 1});
    work = estimate_view_work(cls.data(), d, {0.0f, 0.3f}, f, 0.95f, 0.0f);
  }
};

TEST(Balanced, CutsOnThePredictedTimeAndTheFasterAxis) {
  const OffCentreBall ball;
  const CostProjections& proj = ball.proj;
  const ViewFactorization& f = ball.f;
  const ViewWork& work = ball.work;
  for (int P : {2, 4, 8, 16}) {
    PartitionOptions o;
    o.ranks = P;
    o.cost = &proj;
    o.work = &work;
    for (const char* method : {"1d", "2d"}) {
      const std::string bal = std::string(method) + "-balanced";
      const Partition b = make_partition(bal, f, o);
      const double mine = predicted_slowest_ns(b, f, o);
      // Against the paper's cuts on either axis, and the non-transparent-count cuts (no work tables).
      for (CutAxis axis : {CutAxis::u, CutAxis::v}) {
        PartitionOptions fixed = o;
        fixed.cut_axis = axis;
        EXPECT_LE(mine, predicted_slowest_ns(make_partition(method, f, fixed), f, o) * (1 + 1e-9)) << bal << " P " << P;
        PartitionOptions counts = fixed;  // the strips' minimax is exact; the 2d slabs' greedy is not
        counts.work = nullptr;
        if (bal == "1d-balanced") {
          EXPECT_LE(mine, predicted_slowest_ns(make_partition(bal, f, counts), f, o) * (1 + 1e-6)) << "P " << P;
        }
      }
      if (P <= 4) {
        EXPECT_LT(mine, 0.8 * predicted_slowest_ns(make_partition(method, f, o), f, o)) << bal << " P " << P;
      }
    }
  }
}

TEST(Balanced, TwoDChoosesItsGridWithNoMoreSlabsThanThePapers) {
  // The off-centre ball again (n = 64, sqrt(n) = 8): at P = 13 (prime) the paper's grid is 13 x 1,
  // slice partitioning; at P = 16 it is 2 x 8.
  const OffCentreBall ball;
  const CostProjections& proj = ball.proj;
  const ViewFactorization& f = ball.f;
  const ViewWork& work = ball.work;
  int chose_other = 0;
  for (int P : {4, 6, 12, 13, 16}) {
    PartitionOptions o;
    o.ranks = P;
    o.cost = &proj;
    o.work = &work;
    const Partition b = make_partition("2d-balanced", f, o);
    ASSERT_EQ(b.grid.rows * b.grid.cols, P);
    PartitionOptions on_axis = o;
    on_axis.cut_axis = b.cut_axis;
    const Partition paper = make_partition("2d", f, on_axis);
    EXPECT_LE(b.grid.rows, paper.grid.rows) << "P " << P;  // never more `over` layers than the paper's grid
    // At least as fast (predicted) as the balanced cuts on the paper's grid, on either axis.
    for (CutAxis axis : {CutAxis::u, CutAxis::v}) {
      PartitionOptions fixed = o;
      fixed.cut_axis = axis;
      fixed.grid = make_partition("2d", f, fixed).grid;
      EXPECT_LE(predicted_slowest_ns(b, f, o), predicted_slowest_ns(make_partition("2d-balanced", f, fixed), f, o) * (1 + 1e-9))
          << "P " << P;
    }
    if (P == 13) {
      // A prime P has two grids, the paper's 13 x 1 and 1 x 13: the choice is the faster predicted of the
      // two on either axis (which one depends on the time model's constants).
      EXPECT_EQ(paper.grid.rows, 13);
      double fastest = 1e300;
      for (CutAxis axis : {CutAxis::u, CutAxis::v})
        for (Grid g : {Grid{13, 1}, Grid{1, 13}}) {
          PartitionOptions fixed = o;
          fixed.cut_axis = axis;
          fixed.grid = g;
          fastest = std::min(fastest, predicted_slowest_ns(make_partition("2d-balanced", f, fixed), f, o));
        }
      EXPECT_LE(predicted_slowest_ns(b, f, o), fastest * (1 + 1e-9));
      EXPECT_TRUE(b.grid.rows == 1 || b.grid.rows == 13);
    }
    chose_other += b.grid.rows != paper.grid.rows;
    // Without the time model (the pool's frames) the grid stays the paper's.
    PartitionOptions counts = on_axis;
    counts.time_model = false;
    const Partition c = make_partition("2d-balanced", f, counts);
    EXPECT_EQ(c.grid.rows, paper.grid.rows);
    EXPECT_EQ(c.grid.cols, paper.grid.cols);
    // A grid the options fix is kept.
    PartitionOptions fixed_grid = o;
    fixed_grid.grid = Grid{P / paper.grid.cols, paper.grid.cols};
    EXPECT_EQ(make_partition("2d-balanced", f, fixed_grid).grid.cols, paper.grid.cols);
  }
  EXPECT_GT(chose_other, 0);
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
