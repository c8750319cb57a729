// time_cost_test.cpp: minimax cuts against brute force; the time model's terms; cuts that pay for fixed costs.
#include "partition/time_cost.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>

#include "partition/partition.h"
#include "partition/testing.h"

namespace sw {
namespace {

// Smallest possible largest part cost over every way to cut n items into `parts` (brute force).
double best_max(int n, int parts, int from, const std::function<double(int, int)>& cost) {
  if (parts == 1) return cost(from, n);
  double best = 1e300;
  for (int b = from; b <= n; ++b) best = std::min(best, std::max(cost(from, b), best_max(n, parts - 1, b, cost)));
  return best;
}

TEST(TimeCost, MinimaxCutsAreOptimalForMonotoneCosts) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> U(0, 10);
  for (int trial = 0; trial < 40; ++trial) {
    const int n = 1 + trial % 11, parts = 1 + trial % 4;
    std::vector<double> w(n), pre(n + 1, 0);
    for (int i = 0; i < n; ++i) pre[i + 1] = pre[i] + (w[i] = trial % 3 == 0 && i % 2 ? 0 : U(rng));
    const double fixed = U(rng);  // a non-empty part's fixed cost: not additive
    auto cost = [&](int a, int b) { return a == b ? 0.0 : fixed + pre[b] - pre[a]; };
    const std::vector<int> b = minimax_cuts(n, std::vector<double>(parts, 1.0), cost);
    ASSERT_EQ(int(b.size()), parts + 1);
    EXPECT_EQ(b.front(), 0);
    EXPECT_EQ(b.back(), n);
    double worst = 0;
    for (int p = 0; p < parts; ++p) {
      ASSERT_LE(b[p], b[p + 1]);
      worst = std::max(worst, cost(b[p], b[p + 1]));
    }
    EXPECT_NEAR(worst, best_max(n, parts, 0, cost), 1e-6 * (1 + worst)) << "trial " << trial;
  }
}

TEST(TimeCost, SharesScaleEachPartsCapacity) {
  // 100 unit items, shares 1 : 3: the parts take 25 and 75.
  auto cost = [](int a, int b) { return double(b - a); };
  EXPECT_EQ(minimax_cuts(100, {1.0, 3.0}, cost), (std::vector<int>{0, 25, 100}));
  EXPECT_EQ(minimax_cuts(100, {0.5, 0.5}, cost), (std::vector<int>{0, 50, 100}));
  EXPECT_THROW(minimax_cuts(10, {1.0, 0.0}, cost), std::invalid_argument);
  EXPECT_THROW(minimax_cuts(10, {}, cost), std::invalid_argument);
}

TEST(TimeCost, TermsOfAStripCountScanlinesRunsAndSamples) {
  // 6 x 4 x 5 volume (i, j, k), no shear: strip u = [2, 4) owns lines i = 2, 3 of every slice.
  ViewFactorization f = test::sheared_factorization(6, 4, 5, 0.0, 0.0);
  const CutFrame fr = make_cut_frame(f, CutAxis::u);
  std::vector<int64_t> nt(size_t(5) * 6), runs(nt.size()), comp(nt.size());
  for (int k = 0; k < 5; ++k)
    for (int i = 0; i < 6; ++i) {
      nt[size_t(k) * 6 + i] = i + k;
      runs[size_t(k) * 6 + i] = 1;
      comp[size_t(k) * 6 + i] = k == 0 ? i : 0;  // only the front slice composites
    }
  const ColumnCost c = make_column_cost(5, 6, nt);
  ViewWork w;
  w.axis_k = f.axis_k;
  w.ni = 6;
  w.nj = 4;
  w.nk = 5;
  w.composited_i = comp;
  w.runs_i = runs;
  w.composited_j.assign(size_t(5) * 4, 0);
  w.runs_j.assign(size_t(5) * 4, 0);
  TimeModel m;
  m.per_module = 1000;
  m.per_line = 10;
  m.per_run = 100;
  m.per_sample = 1;
  const StripTime t(fr, c, &w, m);
  const TimeTerms front = t.terms(Range{2, 4}, Range{0, 5}, true), back = t.terms(Range{2, 4}, Range{0, 5}, false);
  EXPECT_EQ(front.lines, 5 * 4);  // every slice, all 4 scanlines, whatever the strip's width
  EXPECT_EQ(front.runs, 5 * 2);
  EXPECT_EQ(front.samples, 2 + 3);                       // slice 0, lines 2 and 3
  EXPECT_EQ(back.samples, 5 * (2 + 3) + 2 * (0 + 1 + 2 + 3 + 4));  // every non-transparent voxel
  EXPECT_DOUBLE_EQ(t.ns(Range{2, 4}, Range{0, 5}, true), 1000 + 10 * 20 + 100 * 10 + 5);
  EXPECT_EQ(predicted_ns(m, t.terms(Range{2, 2}, Range{0, 5}, true)), 0) << "an empty strip costs nothing";
  // Cut u: runs crossing a strip's first line from the left are in its encoding too (3 per slice at line 2).
  ViewWork wc = w;
  wc.crossing_i.assign(size_t(5) * 6, 0);
  for (int k = 0; k < 5; ++k) wc.crossing_i[size_t(k) * 6 + 2] = 3;
  const StripTime tc(fr, c, &wc, m);
  EXPECT_EQ(tc.terms(Range{2, 4}, Range{0, 5}, true).runs, 5 * 2 + 5 * 3);
  EXPECT_EQ(tc.terms(Range{3, 4}, Range{0, 5}, true).runs, 5 * 1) << "nothing crosses line 3";

  // Cut v: the scanlines are the lines, owned plus a halo line per side.
  const CutFrame fv = make_cut_frame(f, CutAxis::v);
  const ColumnCost uniform = uniform_column_cost(5, 4, 6);
  const StripTime tv(fv, uniform, nullptr, m);
  EXPECT_EQ(tv.terms(Range{1, 2}, Range{0, 5}, true).lines, 5 * 3);
  EXPECT_EQ(tv.terms(Range{1, 2}, Range{0, 5}, true).runs, 0) << "no ViewWork: runs unknown";
}

// A hand-made ViewWork for f: random runs and samples per line, and per slice the scanlines [j_lo, j_hi) with runs
// (slice 1 has none).
ViewWork random_work(const ViewFactorization& f, std::mt19937& rng) {
  ViewWork w;
  w.axis_k = f.axis_k;
  w.ni = f.ni;
  w.nj = f.nj;
  w.nk = f.nk;
  auto fill = [&](int n) {
    std::vector<int64_t> v(size_t(f.nk) * n);
    for (auto& x : v) x = rng() % 7;
    return v;
  };
  w.runs_i = fill(f.ni);
  w.runs_j = fill(f.nj);
  w.composited_i = fill(f.ni);
  w.composited_j = fill(f.nj);
  for (int k = 0; k < f.nk; ++k) {
    const int lo = int(rng() % f.nj), hi = k == 1 ? lo : lo + 1 + int(rng() % (f.nj - lo));
    w.j_lo.push_back(lo);
    w.j_hi.push_back(hi);
  }
  return w;
}

TEST(TimeCost, ScanlinesAndSlicesWalkedAreThoseWithRuns) {
  // 6 x 5 x 4 volume, no shear; slice k's scanlines with runs are [k, k + 2) (slice 3: none).
  ViewFactorization f = test::sheared_factorization(6, 5, 4, 0.0, 0.0);
  ViewWork w;
  w.axis_k = f.axis_k;
  w.ni = 6;
  w.nj = 5;
  w.nk = 4;
  w.runs_i.assign(size_t(4) * 6, 1);
  w.composited_i.assign(size_t(4) * 6, 0);
  w.runs_j.assign(size_t(4) * 5, 1);
  w.composited_j.assign(size_t(4) * 5, 0);
  w.j_lo = {0, 1, 2, 3};
  w.j_hi = {2, 3, 4, 3};
  TimeModel m;
  m.per_slice = 100;
  m.per_line = 1;
  // Cut u: a strip walks every scanline with runs of each slice it touches, whatever its width.
  const CutFrame fu = make_cut_frame(f, CutAxis::u);
  const ColumnCost cu = uniform_column_cost(4, 6, 5);
  const StripTime tu(fu, cu, &w, m);
  const TimeTerms su = tu.terms(Range{2, 3}, Range{0, 4}, true);
  EXPECT_EQ(su.lines, 2 + 2 + 2 + 0);
  EXPECT_EQ(su.slices, 3) << "slice 3 has no run";
  EXPECT_DOUBLE_EQ(tu.ns(Range{2, 3}, Range{0, 4}, true), 3 * 100 + 6);
  // Cut v: the scanlines a strip reads (owned plus a halo line per side) that hold runs.
  const CutFrame fv = make_cut_frame(f, CutAxis::v);
  const ColumnCost cv = uniform_column_cost(4, 5, 6);
  const StripTime tv(fv, cv, &w, m);
  const TimeTerms sv = tv.terms(Range{3, 4}, Range{0, 4}, true);  // reads scanlines [2, 5)
  EXPECT_EQ(sv.lines, 0 + 1 + 2 + 0);
  EXPECT_EQ(sv.slices, 2);
  EXPECT_EQ(tv.terms(Range{0, 1}, Range{3, 4}, true).slices, 0) << "slice 3 is walked by no strip";
  EXPECT_FALSE(tv.terms(Range{0, 1}, Range{3, 4}, true).empty) << "it still holds a module";
}

TEST(TimeCost, FullDepthStripCutsAreOptimalOnTheTermsOfTheirStrips) {
  // strip_cuts' fast full-depth terms (prefix sums over columns) must be terms() over all slices: then its two
  // parts are the best single cut for the slowest predicted strip, found here by trying every cut with terms().
  std::mt19937 rng(9);
  TimeModel m;
  m.per_module = 50;
  m.per_slice = 40;
  m.per_line = 3;
  m.per_run = 5;
  m.per_sample = 1;
  for (int trial = 0; trial < 12; ++trial) {
    const double su = trial % 3 == 0 ? 0.0 : 0.8 - 0.2 * (trial % 5), sv = trial % 2 ? 0.6 : -0.4;
    ViewFactorization f = test::sheared_factorization(7 + trial % 4, 6 + trial % 3, 5 + trial % 4, su, sv);
    const ViewWork w = random_work(f, rng);
    for (CutAxis axis : {CutAxis::u, CutAxis::v}) {
      const CutFrame fr = make_cut_frame(f, axis);
      std::vector<int64_t> nt(size_t(fr.nk) * fr.n_cut);
      for (auto& x : nt) x = rng() % 9;
      const ColumnCost c = make_column_cost(fr.nk, fr.n_cut, nt);
      const StripTime t(fr, c, &w, m);
      auto slowest = [&](int cut) {
        return std::max(t.ns(Range{0, cut}, Range{0, fr.nk}, true), t.ns(Range{cut, fr.extent}, Range{0, fr.nk}, true));
      };
      double best = 1e300;
      for (int cut = 0; cut <= fr.extent; ++cut) best = std::min(best, slowest(cut));
      const std::vector<int> b = t.strip_cuts(2, {});
      EXPECT_NEAR(slowest(b[1]), best, 1e-6 * best) << "trial " << trial << " axis " << (axis == CutAxis::u ? "u" : "v");
    }
  }
}

TEST(TimeCost, FixedCostPerScanlineWidensTheStripsThatPayIt) {
  // A sheared volume cut along u: every touched slice costs all its scanlines, so the edge strips (which touch
  // few slices of the parallelogram) get more columns than with equal voxel counts, and the slowest is faster.
  ViewFactorization f = test::sheared_factorization(40, 50, 60, 0.9, 0.0);
  const CutFrame fr = make_cut_frame(f, CutAxis::u);
  const ColumnCost c = uniform_column_cost(60, 40, 50);
  TimeModel m;
  m.per_line = 20;
  m.per_sample = 1;
  const StripTime t(fr, c, nullptr, m);
  const int P = 8;
  const std::vector<int> mine = t.strip_cuts(P, {}), paper = equal_cuts(column_voxels(fr, Range{0, fr.nk}), P);
  auto slowest = [&](const std::vector<int>& b) {
    double s = 0;
    for (int p = 0; p < P; ++p) s = std::max(s, t.ns(Range{b[p], b[p + 1]}, Range{0, fr.nk}, true));
    return s;
  };
  EXPECT_LT(slowest(mine), 0.95 * slowest(paper));
  EXPECT_GT(mine[1] - mine[0], paper[1] - paper[0]) << "the first strip touches fewest slices";
}

}  // namespace
}  // namespace sw
