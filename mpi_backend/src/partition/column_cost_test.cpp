// column_cost_test.cpp: mask projections and the per-view nk x n_cut cost table against brute force.
#include "partition/column_cost.h"
#include "partition/cut_frame.h"

#include <gtest/gtest.h>

#include <random>

#include "partition/testing.h"

namespace sw {
namespace {

// A mask of dims d with about a third of its voxels set, the same for the same seed.
std::vector<uint8_t> random_mask(const std::array<int, 3>& d, unsigned seed) {
  std::mt19937 rng(seed);
  std::vector<uint8_t> mask(size_t(d[0]) * d[1] * d[2]);
  for (auto& m : mask) m = rng() % 3 == 0;
  return mask;
}

TEST(ColumnCost, ProjectionsMatchBruteForce) {
  std::array<int, 3> d{7, 5, 4};
  const std::vector<uint8_t> mask = random_mask(d, 3);
  CostProjections p = cost_projections(mask, d);
  int64_t total = 0;
  for (uint8_t m : mask) total += m;
  EXPECT_EQ(p.total, total);
  auto at = [&](int x, int y, int z) { return mask[(size_t(z) * d[1] + y) * d[0] + x]; };
  for (int ka = 0; ka < 3; ++ka)
    for (int la = 0; la < 3; ++la) {
      if (ka == la) continue;
      ColumnCost c = column_cost(p, ka, la);
      ASSERT_EQ(c.nk, d[ka]);
      ASSERT_EQ(c.n_cut, d[la]);
      int sa = 3 - ka - la;  // the axis each line runs along
      for (int k = 0; k < d[ka]; ++k)
        for (int l = 0; l < d[la]; ++l) {
          int64_t want = 0;
          for (int s = 0; s < d[sa]; ++s) {
            int q[3];
            q[ka] = k;
            q[la] = l;
            q[sa] = s;
            want += at(q[0], q[1], q[2]);
          }
          EXPECT_EQ(c.at(k, l), want) << "k axis " << ka << " line axis " << la;
        }
      for (int k = 0; k < c.nk; ++k) {
        int64_t s = 0;
        for (int l = 1; l < c.n_cut; ++l) s += c.at(k, l);
        EXPECT_EQ(c.sum(k, Range{1, c.n_cut + 5}), s) << "sum clips to the slice";
      }
    }
}

TEST(ColumnCost, HeldBytesCountTheTablesAndProjections) {
  const std::array<int, 3> d{7, 5, 4};
  const CostProjections p = cost_projections(random_mask(d, 3), d);
  EXPECT_GE(held_bytes(p), sizeof(int64_t) * (5 * 4 + 7 * 4 + 7 * 5));
  EXPECT_LE(held_bytes(p), 2 * sizeof(int64_t) * (5 * 4 + 7 * 4 + 7 * 5));
  const ColumnCost t = column_cost(p, 2, 1);  // slices along z, lines along y: 4 x 5 counts, 4 x 6 prefixes
  EXPECT_GE(held_bytes(t), sizeof(int64_t) * (4 * 5 + 4 * 6));
  EXPECT_EQ(held_bytes(CostProjections{}), 0u);
  EXPECT_EQ(held_bytes(ColumnCost{}), 0u);
}

TEST(ColumnCost, UniformAndMismatch) {
  ColumnCost u = uniform_column_cost(3, 4, 9);
  EXPECT_EQ(u.sum(2, Range{0, 4}), 36);
  EXPECT_EQ(u.sum(1, Range{3, 2}), 0);
  ViewFactorization f = test::sheared_factorization(4, 5, 6, 0.1, 0.1);
  std::vector<uint8_t> mask(7 * 5 * 4, 1);
  CostProjections p = cost_projections(mask, {7, 5, 4});
  EXPECT_THROW(column_cost_for(f, CutAxis::u, &p), std::invalid_argument);
  EXPECT_THROW(cost_projections(mask, {7, 5, 5}), std::invalid_argument);
}

// The table kept per thread is the one column_cost_for builds; it is built again when the
// counts change, even in the same projections object, and kept while they do not.
TEST(ColumnCost, SharedTableFollowsTheCountsAndIsKeptWhileTheyHold) {
  std::array<int, 3> d{7, 5, 4};
  const std::vector<uint8_t> mask = random_mask(d, 5);
  CostProjections p = cost_projections(mask, d);
  ViewFactorization f = test::sheared_factorization(7, 5, 4, 0.1, 0.2);
  ASSERT_EQ(f.axis_k, 2);
  auto same = [](const ColumnCost& a, const ColumnCost& b) {
    return a.nk == b.nk && a.n_cut == b.n_cut && a.count == b.count && a.prefix == b.prefix;
  };
  for (CutAxis axis : {CutAxis::u, CutAxis::v}) {
    SCOPED_TRACE(axis == CutAxis::u ? "cut u" : "cut v");
    std::shared_ptr<const ColumnCost> a = shared_column_cost_for(f, axis, &p);
    EXPECT_TRUE(same(*a, column_cost_for(f, axis, &p)));
    EXPECT_EQ(shared_column_cost_for(f, axis, &p), a) << "the same counts: the same table";
    CostProjections copy = p;  // another object, the same counts
    EXPECT_EQ(shared_column_cost_for(f, axis, &copy), a);
    // One voxel more on a line: the table follows.
    const int summed = 3 - f.axis_k - (axis == CutAxis::u ? f.axis_i : f.axis_j);
    copy.along[summed][3] += 1;
    std::shared_ptr<const ColumnCost> b = shared_column_cost_for(f, axis, &copy);
    EXPECT_NE(b, a);
    EXPECT_TRUE(same(*b, column_cost_for(f, axis, &copy)));
    EXPECT_FALSE(same(*b, *a));
    // Uniform tables (no projections) are kept apart from the counted ones.
    std::shared_ptr<const ColumnCost> u = shared_column_cost_for(f, axis, nullptr);
    EXPECT_TRUE(same(*u, column_cost_for(f, axis, nullptr)));
    EXPECT_EQ(shared_column_cost_for(f, axis, nullptr), u);
  }
}

// Projections with an id are matched by it: the counts are not compared (the caller promises a new id
// or 0 when they change), so counts changed under the same id keep the table; with id 0, or another
// id, they are compared whole again, and equal counts under a new id still find the table.
TEST(ColumnCost, SharedTableMatchesProjectionsByTheirId) {
  std::array<int, 3> d{7, 5, 4};
  CostProjections p = cost_projections(random_mask(d, 7), d);
  p.id = new_cost_projections_id();
  EXPECT_NE(p.id, 0u);
  EXPECT_NE(new_cost_projections_id(), p.id);
  ViewFactorization f = test::sheared_factorization(7, 5, 4, 0.2, 0.1);
  for (CutAxis axis : {CutAxis::u, CutAxis::v}) {
    SCOPED_TRACE(axis == CutAxis::u ? "cut u" : "cut v");
    std::shared_ptr<const ColumnCost> a = shared_column_cost_for(f, axis, &p);
    CostProjections changed = p;
    const int summed = 3 - f.axis_k - (axis == CutAxis::u ? f.axis_i : f.axis_j);
    changed.along[summed][2] += 5;
    EXPECT_EQ(shared_column_cost_for(f, axis, &changed), a) << "the same id: the table it named";
    changed.id = 0;
    std::shared_ptr<const ColumnCost> b = shared_column_cost_for(f, axis, &changed);
    EXPECT_NE(b, a) << "id 0: the counts are compared";
    EXPECT_EQ(b->count, column_cost_for(f, axis, &changed).count);
    CostProjections renamed = p;
    renamed.id = new_cost_projections_id();
    EXPECT_EQ(shared_column_cost_for(f, axis, &renamed), a) << "a new id over the same counts";
  }
}

// column_costs (the balanced cuts' per-column weights) is the ownership rule line by line,
// column_of included: lines whose l + io(k) falls below 0 or past the last column pile onto the end
// columns, whole slices too, for any slab of slices. The frame's offsets are set by hand to reach
// every case (the contiguous middle, both clamps, a slice entirely off either side).
TEST(ColumnCost, ColumnCostsFollowTheOwnershipRuleLineByLine) {
  std::mt19937 rng(11);
  for (int n_cut : {1, 5, 17, 64}) {
    const int nk = 9;
    CutFrame fr;
    fr.n_cut = n_cut;
    fr.n_other = 3;
    fr.nk = nk;
    fr.extent = n_cut + 4;
    const int offsets[nk] = {0, 2, 4, -1, -3, fr.extent - 2, -n_cut - 2, fr.extent + 3, 1};
    fr.io.assign(offsets, offsets + nk);
    fr.jo.assign(nk, 0);
    std::vector<int64_t> counts(size_t(nk) * n_cut);
    for (int64_t& c : counts) c = int64_t(rng() % 1000);
    const ColumnCost cost = make_column_cost(nk, n_cut, counts);
    for (Range slices : {Range{0, nk}, Range{2, 7}, Range{5, 5}, Range{6, 8}}) {
      SCOPED_TRACE("n_cut " + std::to_string(n_cut) + ", slices [" + std::to_string(slices.lo) + ", " +
                   std::to_string(slices.hi) + ")");
      std::vector<int64_t> want(fr.extent, 0);
      for (int k = slices.lo; k < slices.hi; ++k)
        for (int l = 0; l < n_cut; ++l) want[fr.column_of(k, l)] += cost.at(k, l);
      EXPECT_EQ(column_costs(fr, cost, slices), want);
    }
  }
}

}  // namespace
}  // namespace sw
