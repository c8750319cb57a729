// paper_formulas_test.cpp: Eqs. (1)-(8), (14)-(21) as printed against a numeric equal-area solution.
//
// Three views of one question, for n x n x n volumes sheared by t = tan(theta):
//   numeric:   the continuous model integrated numerically and cut by bisection;
//   exact:     paper::cut_position / widths_*_exact (closed form, piecewise);
//   discrete:  the real partitioner on an n^3 volume (integer columns, integer slices).
// Printed equations that hold agree with all three; the ones that do not are shown to
// disagree, and their corrected forms to agree. docs/partition.md lists the results.
#include "partition/paper_formulas.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>

#include "partition/cut_frame.h"
#include "partition/partition.h"
#include "partition/testing.h"

namespace sw {
namespace {

constexpr double kN = 256;  // volume side for the discrete checks

// ---------------------------------------------------------------- numeric model

// Column height of the parallelogram {0 <= k <= n, kt <= u < kt + n} at u.
double height_at(double n, double t, double u) {
  if (t == 0) return (u >= 0 && u < n) ? n : 0;
  return std::max(0.0, std::min(n, u / t) - std::max(0.0, (u - n) / t));
}

// Simpson's rule on [a, b] with m (even) intervals.
double integrate(const std::function<double(double)>& g, double a, double b, int m = 4000) {
  if (b <= a) return 0;
  double h = (b - a) / m, s = g(a) + g(b);
  for (int q = 1; q < m; ++q) s += g(a + q * h) * (q % 2 ? 4 : 2);
  return s * h / 3;
}

// Bisection for x in [a, b] with F(x) = target, F increasing.
double bisect(const std::function<double(double)>& F, double a, double b, double target) {
  for (int it = 0; it < 80; ++it) {
    double m = 0.5 * (a + b);
    (F(m) < target ? a : b) = m;
  }
  return 0.5 * (a + b);
}

// Numeric equal-area cut: u with integral_0^u height = fraction * n^2. The integrand has kinks at
// n t and n, so the integral is split there.
double numeric_cut(double n, double t, double fraction) {
  auto area = [&](double u) {
    double s = 0, prev = 0;
    for (double kink : {n * t, n, u}) {
      double hi = std::min(kink, u);
      if (hi > prev) s += integrate([&](double x) { return height_at(n, t, x); }, prev, hi);
      prev = std::max(prev, hi);
    }
    return s;
  };
  return bisect(area, 0, n * (1 + t), fraction * n * n);
}

// Numeric slab widths of strip j, slab i from the top, [i][j].
std::vector<std::vector<double>> numeric_widths_2d(double n, int Pv, int Ph, double t) {
  std::vector<std::vector<double>> w(Pv, std::vector<double>(Ph));
  for (int j = 0; j < Ph; ++j) {
    double a = numeric_cut(n, t, double(j) / Ph), b = numeric_cut(n, t, double(j + 1) / Ph);
    auto h = [&](double k) { return std::max(0.0, std::min(b, k * t + n) - std::max(a, k * t)); };
    auto above = [&](double kappa) { return integrate(h, kappa, n, 2000); };  // area above level kappa
    double total = above(0);
    std::vector<double> lv(Pv + 1);
    lv[0] = n;
    lv[Pv] = 0;
    // above() decreases in kappa: bisect on -above.
    for (int m = 1; m < Pv; ++m)
      lv[m] = bisect([&](double k) { return -above(k); }, 0, n, -total * m / Pv);
    for (int i = 0; i < Pv; ++i) w[i][j] = std::max(0.0, std::min(b, lv[i] * t + n) - std::max(a, lv[i + 1] * t));
  }
  return w;
}

// ---------------------------------------------------------------- discrete partitions

ViewFactorization cube(double t) { return test::sheared_factorization(int(kN), int(kN), int(kN), t, 0.0, true); }

std::vector<int> discrete_widths_1d(int P, double t) {
  PartitionOptions o;
  o.ranks = P;
  o.cut_axis = CutAxis::u;
  Partition p = make_partition("1d", cube(t), o);
  std::vector<int> w;
  for (const Module& m : p.modules) w.push_back(m.strip.size());
  return w;
}

// Columns of its strip where a slab owns voxels, [i][j] with i = slab from the top (Pv-1-row).
std::vector<std::vector<int>> discrete_widths_2d(int Pv, int Ph, double t) {
  ViewFactorization f = cube(t);
  PartitionOptions o;
  o.ranks = Pv * Ph;
  o.grid = Grid{Pv, Ph};
  o.cut_axis = CutAxis::u;
  Partition p = make_partition("2d", f, o);
  CutFrame fr = make_cut_frame(f, CutAxis::u);
  std::vector<std::vector<int>> w(Pv, std::vector<int>(Ph, 0));
  for (const Module& m : p.modules) {
    std::vector<bool> used(fr.extent, false);
    for (int k = m.slices.lo; k < m.slices.hi; ++k) {
      Range own = m.owned_at(k);
      for (int l = own.lo; l < own.hi; ++l) used[fr.column_of(k, l)] = true;
    }
    int c = 0;
    for (bool b : used) c += b;
    w[Pv - 1 - m.row][m.col] = c;
  }
  return w;
}

constexpr double kDiscreteTol = 2.5;  // columns: integer cuts, floor(k t) offsets, the +1 image column

// ---------------------------------------------------------------- the exact model itself

TEST(PaperFormulas, ExactCutsMatchNumericEqualArea) {
  for (double t : {0.0, 0.01, 0.3, 0.5, 0.8, 1.0})
    for (double fr : {0.0, 0.01, 0.1, 0.25, 0.5, 0.61, 0.9, 0.99, 1.0})
      EXPECT_NEAR(paper::cut_position(kN, t, fr), numeric_cut(kN, t, fr), 1e-6 * kN) << "t " << t << " f " << fr;
}

TEST(PaperFormulas, Exact2dMatchesNumeric) {
  struct G {
    int Pv, Ph;
    double t;
  };
  for (G g : {G{4, 4, 1.0}, G{8, 4, 1.0}, G{4, 8, 0.8}, G{3, 5, 0.9}, G{4, 4, 0.5}, G{4, 4, 0.25}, G{2, 1, 0.6}}) {
    auto ex = paper::widths_2d_exact(kN, g.Pv, g.Ph, g.t);
    auto nu = numeric_widths_2d(kN, g.Pv, g.Ph, g.t);
    for (int i = 0; i < g.Pv; ++i)
      for (int j = 0; j < g.Ph; ++j)
        EXPECT_NEAR(ex[i][j], nu[i][j], 1e-4 * kN) << g.Pv << "x" << g.Ph << " t " << g.t << " (" << i << "," << j << ")";
  }
}

TEST(PaperFormulas, DiscretePartitionMatchesExactModel) {
  for (int P : {2, 3, 5, 8, 13, 16})
    for (double t : {0.0, 0.1, 0.25, 0.5, 0.8, 1.0}) {
      std::vector<double> ex = paper::widths_1d_exact(kN, P, t);
      std::vector<int> d = discrete_widths_1d(P, t);
      for (int i = 0; i < P; ++i) EXPECT_NEAR(d[i], ex[i], kDiscreteTol) << "P " << P << " t " << t << " i " << i;
    }
  for (auto g : {std::array<double, 3>{4, 4, 1.0}, {8, 4, 1.0}, {4, 8, 0.8}, {4, 4, 0.5}, {4, 4, 0.25}, {2, 8, 0.6}}) {
    int Pv = int(g[0]), Ph = int(g[1]);
    auto ex = paper::widths_2d_exact(kN, Pv, Ph, g[2]);
    auto d = discrete_widths_2d(Pv, Ph, g[2]);
    for (int i = 0; i < Pv; ++i)
      for (int j = 0; j < Ph; ++j)
        EXPECT_NEAR(d[i][j], ex[i][j], kDiscreteTol) << Pv << "x" << Ph << " t " << g[2] << " (" << i << "," << j << ")";
  }
}

// ---------------------------------------------------------------- 1-D, printed equations that hold

TEST(PaperFormulas, PrintedEquationsThatHold1d) {
  for (int P = 2; P <= 64; ++P)
    for (double t = 0.02; t <= 1.0 + 1e-12; t += 0.02) {
      std::vector<double> ex = paper::widths_1d_exact(kN, P, t);
      PartitionCase c = classify_case(t, P);
      int k = paper::trapezoid_k(P, t);
      if (c == PartitionCase::steep) {
        EXPECT_NEAR(paper::eq1(kN, P, t), ex[0], 1e-9 * kN) << "Eq. 1, P " << P << " t " << t;
        for (int i = 1; i <= k; ++i) EXPECT_NEAR(paper::eq2(kN, P, t, i), ex[i], 1e-9 * kN) << "Eq. 2 left";
        for (int i = P - k - 1; i <= P - 2; ++i) EXPECT_NEAR(paper::eq2(kN, P, t, i), ex[i], 1e-9 * kN) << "Eq. 2 right";
      } else if (c == PartitionCase::shallow) {
        EXPECT_NEAR(paper::eq7(kN, P, t), ex[0], 1e-9 * kN) << "Eq. 7, P " << P << " t " << t;
        EXPECT_NEAR(paper::eq7(kN, P, t), ex[P - 1], 1e-9 * kN);
        for (int i = 1; i <= P - 2; ++i) {
          EXPECT_NEAR(paper::eq8(kN, P), ex[i], 1e-9 * kN) << "Eq. 8";
        }
      }
    }
  // Case 2 needs t = 2/P exactly.
  for (int P = 2; P <= 64; ++P) {
    double t = 2.0 / P;
    std::vector<double> ex = paper::widths_1d_exact(kN, P, t);
    EXPECT_EQ(classify_case(t, P), PartitionCase::exact);
    EXPECT_NEAR(paper::eq5(kN, t), ex[0], 1e-9 * kN) << "Eq. 5, P " << P;
    for (int i = 1; i <= P - 2; ++i) EXPECT_NEAR(paper::eq6(kN, P, t), ex[i], 1e-9 * kN) << "Eq. 6, P " << P;
  }
}

// ---------------------------------------------------------------- 1-D, printed equations that do not

TEST(PaperFormulas, Eq3AsPrintedIsWrong) {
  // P = 8, tan = 0.8: k = 2; the pentagon M_3 runs from n sqrt(0.6) = 0.775 n to n (4/8 + 0.4) = 0.9 n.
  const int P = 8;
  const double t = 0.8;
  std::vector<double> ex = paper::widths_1d_exact(kN, P, t);
  std::vector<int> d = discrete_widths_1d(P, t);
  double printed = paper::eq3(kN, P, t);  // n((k+1)/P + t/2 + 1 - sqrt(2(k+1)t/P)) = 1.0004 n: wider than a slice
  double corrected = paper::eq3_corrected(kN, P, t);
  EXPECT_NEAR(ex[3], 0.12540 * kN, 1e-4 * kN);
  EXPECT_GT(std::fabs(printed - ex[3]), 0.8 * kN) << "printed Eq. 3 = " << printed / kN << " n";
  EXPECT_GT(std::fabs(printed - d[3]), 100) << "the partitioner's M_3 is " << d[3] << " columns";
  EXPECT_NEAR(corrected, ex[3], 1e-9 * kN);
  EXPECT_NEAR(corrected, ex[4], 1e-9 * kN) << "M_{P-k-2}, the mirror";
  EXPECT_NEAR(d[3], corrected, kDiscreteTol);
  // Corrected Eq. 3 holds wherever Case 1 has pentagons (P >= 2k+4), and the hexagon form for P = 2k+3.
  int pentagons = 0, hexagons = 0;  // (P, tan) cases checked of each form
  for (int P2 = 3; P2 <= 64; ++P2)
    for (double t2 = 0.02; t2 < 1.0; t2 += 0.02) {
      if (classify_case(t2, P2) != PartitionCase::steep) continue;
      int k = paper::trapezoid_k(P2, t2);
      if (P2 < 2 * k + 3) continue;
      (P2 == 2 * k + 3 ? hexagons : pentagons) += 1;
      std::vector<double> e2 = paper::widths_1d_exact(kN, P2, t2);
      EXPECT_NEAR(paper::eq3_corrected(kN, P2, t2), e2[k + 1], 1e-9 * kN) << "P " << P2 << " t " << t2;
    }
  EXPECT_GT(pentagons, 0);  // 2672 today
  EXPECT_GT(hexagons, 0);   // 70 today
}

TEST(PaperFormulas, Eq3HexagonWhenOneMiddleModule) {
  // P = 3, tan = 1: k = 0, P = 2k+3: M_1 is both "pentagons", spanning both kinks (n t and n):
  // 2n - 2n sqrt(2/3) = 0.367 n, where the pentagon form gives 2/3 + 1/2 - sqrt(2/3) = 0.350 n.
  const int P = 3;
  const double t = 1.0;
  std::vector<double> ex = paper::widths_1d_exact(kN, P, t);
  double pentagon_only = kN * (2.0 / P + 0.5 * t - std::sqrt(2 * t / P));  // the P >= 2k+4 form
  EXPECT_GT(std::fabs(pentagon_only - ex[1]), 4.0) << "the pentagon form misses the right triangle";
  EXPECT_NEAR(paper::eq3_corrected(kN, P, t), ex[1], 1e-9 * kN);
  EXPECT_NEAR(discrete_widths_1d(P, t)[1], ex[1], kDiscreteTol);
  EXPECT_GT(std::fabs(discrete_widths_1d(P, t)[1] - pentagon_only), 2.0);
}

TEST(PaperFormulas, Eq4AsPrintedIsNegative) {
  // P = 16, tan = 0.5: k = 3, rectangles M_5..M_10, each n/16 = 16 columns.
  const int P = 16;
  const double t = 0.5;
  double printed = paper::eq4(kN, P, t);  // n/(P-k) (3t/2 - (k+1)t/P - 2) = -0.106 n
  EXPECT_LT(printed, 0) << "a negative width";
  std::vector<double> ex = paper::widths_1d_exact(kN, P, t);
  std::vector<int> d = discrete_widths_1d(P, t);
  for (int i = 5; i <= 10; ++i) {
    EXPECT_NEAR(paper::eq4_corrected(kN, P), ex[i], 1e-9 * kN);
    EXPECT_NEAR(d[i], kN / P, kDiscreteTol);
  }
  // 3t/2 - 2 < 0 for every t <= 1: printed Eq. 4 is never a width.
  for (int P2 = 3; P2 <= 64; ++P2)
    for (double t2 = 2.0 / P2 + 0.01; t2 <= 1.0; t2 += 0.05) EXPECT_LT(paper::eq4(kN, P2, t2), 0);
}

TEST(PaperFormulas, Eq7AtOneRank) {
  // P = 1 is Case 3 (tan < 2); both "end trapezoids" are the one module, which is the whole image.
  for (double t : {0.0, 0.3, 1.0}) {
    EXPECT_NEAR(paper::eq7_corrected(kN, 1, t), kN * (1 + t), 1e-9 * kN);
    if (t > 0) {
      EXPECT_GT(std::fabs(paper::eq7(kN, 1, t) - kN * (1 + t)), 1.0);
    }
  }
}

TEST(PaperFormulas, Tan1WithEvenPHasNoPentagons) {
  // tan = 1, P even: k + 1 = P/2, so the labels "pentagon M_{k+1}" and "trapezoid M_{P-k-1}" name the same
  // module; it is a trapezoid (U_{k+1} = n t = n is the kink), and Eq. 3 (even corrected) does not apply.
  for (int P : {4, 8, 16, 32}) {
    int k = paper::trapezoid_k(P, 1.0);
    EXPECT_EQ(k + 1, P / 2);
    std::vector<double> ex = paper::widths_1d_exact(kN, P, 1.0);
    EXPECT_GT(std::fabs(paper::eq3_corrected(kN, P, 1.0) - ex[k + 1]), 0.1) << "P " << P;
    std::vector<double> c = paper::widths_1d_corrected(kN, P, 1.0);
    for (int i = 0; i < P; ++i) EXPECT_NEAR(c[i], ex[i], 1e-9 * kN) << "P " << P << " i " << i;
    std::vector<int> d = discrete_widths_1d(P, 1.0);
    for (int i = 0; i < P; ++i) EXPECT_NEAR(d[i], ex[i], kDiscreteTol) << "P " << P << " i " << i;
  }
}

TEST(PaperFormulas, Corrected1dEqualsExactEverywhere) {
  for (int P = 1; P <= 64; ++P)
    for (double t : {0.0, 1e-6, 0.05, 0.125, 0.2, 0.25, 1.0 / 3, 0.5, 0.7, 0.8, 0.9, 0.95, 1.0, 2.0 / P}) {
      if (t > 1) continue;
      std::vector<double> c = paper::widths_1d_corrected(kN, P, t), ex = paper::widths_1d_exact(kN, P, t);
      for (int i = 0; i < P; ++i) ASSERT_NEAR(c[i], ex[i], 1e-7 * kN) << "P " << P << " t " << t << " i " << i;
    }
}

// ---------------------------------------------------------------- 2-D

TEST(PaperFormulas, Eq14AsPrintedIsWrong) {
  // Pv = Ph = 4, tan = 1 (Case 1): the end triangle [0, n sqrt(1/2)] cut into 4 slabs of equal area.
  auto ex = paper::widths_2d_exact(kN, 4, 4, 1.0);
  auto d = discrete_widths_2d(4, 4, 1.0);
  double strip = paper::eq1(kN, 4, 1.0);  // 0.707 n
  double printed = paper::eq14(kN, 4, 4, 1.0, 3, 0);  // n sqrt(2t/Ph) (i+1)/sqrt(Pv) = 1.414 n
  EXPECT_GT(printed, strip + 1) << "a slab wider than its strip";
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(paper::eq14_corrected(kN, 4, 4, 1.0, i, 0), ex[i][0], 1e-9 * kN);
    EXPECT_NEAR(paper::eq14_corrected(kN, 4, 4, 1.0, i, 3), ex[i][3], 1e-9 * kN);
    EXPECT_NEAR(d[i][0], ex[i][0], kDiscreteTol);
  }
  EXPECT_NEAR(paper::eq14(kN, 4, 4, 1.0, 0, 0), ex[0][0], 1e-9 * kN) << "printed and corrected agree at i = 0";
  EXPECT_GT(std::fabs(paper::eq14(kN, 4, 4, 1.0, 1, 0) - ex[1][0]), 10);
}

TEST(PaperFormulas, Eq15IgnoresTheStripsTopTriangle) {
  // Pv = 8, Ph = 4, tan = 1: strip 1 is [0.707 n, n], 75 columns; its top slab lies inside the
  // strip's top triangle (1/8 of the area < (sqrt 2 - 1)^2 = 0.17), so it is n/4 = 64 wide, not 75.
  auto ex = paper::widths_2d_exact(kN, 8, 4, 1.0);
  auto d = discrete_widths_2d(8, 4, 1.0);
  double printed = paper::eq15(kN, 8, 4, 1.0, 0, 1);
  EXPECT_NEAR(printed, 0.29289 * kN, 1e-4 * kN);
  EXPECT_NEAR(ex[0][1], 0.25 * kN, 1e-9 * kN);
  EXPECT_GT(std::fabs(printed - ex[0][1]), 8);
  EXPECT_NEAR(d[0][1], ex[0][1], kDiscreteTol);
  for (int i = 0; i < 8; ++i) {
    EXPECT_NEAR(paper::eq15_corrected(kN, 8, 4, 1.0, i, 1), ex[i][1], 1e-9 * kN) << i;
    EXPECT_NEAR(paper::eq15_corrected(kN, 8, 4, 1.0, i, 2), ex[i][2], 1e-9 * kN) << i;
  }
}

TEST(PaperFormulas, Eq16And17InheritEq3And4) {
  // Pv = 4, Ph = 8, tan = 0.8: k = 2, pentagon strips 3 and 4; Pv = 2, Ph = 16, tan = 0.5: rectangles.
  auto ex = paper::widths_2d_exact(kN, 4, 8, 0.8);
  auto d = discrete_widths_2d(4, 8, 0.8);
  for (int i = 0; i < 4; ++i) {
    EXPECT_GT(std::fabs(paper::eq16(kN, 4, 8, 0.8, i, 3) - ex[i][3]), 100);
    EXPECT_NEAR(paper::eq16_corrected(kN, 4, 8, 0.8, i, 3), ex[i][3], 1e-9 * kN) << i;
    EXPECT_NEAR(paper::eq16_corrected(kN, 4, 8, 0.8, i, 4), ex[i][4], 1e-9 * kN) << i;
    EXPECT_NEAR(d[i][3], ex[i][3], kDiscreteTol);
  }
  auto ex2 = paper::widths_2d_exact(kN, 2, 16, 0.5);
  for (int i = 0; i < 2; ++i)
    for (int j = 5; j <= 10; ++j) {
      EXPECT_LT(paper::eq17(kN, 2, 16, 0.5, i, j), 0);
      EXPECT_NEAR(paper::eq17_corrected(kN, 2, 16, 0.5, i, j), ex2[i][j], 1e-9 * kN);
    }
}

TEST(PaperFormulas, Eq18AsPrintedIsWrong) {
  // tan = 2/Ph exactly: Pv = 4, Ph = 4, tan = 0.5; the end strip is the triangle [0, n t].
  auto ex = paper::widths_2d_exact(kN, 4, 4, 0.5);
  auto d = discrete_widths_2d(4, 4, 0.5);
  EXPECT_GT(paper::eq18(kN, 4, 4, 0.5, 3, 0), kN * 0.5 + 1) << "printed: 2 n t, twice the strip";
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(paper::eq18_corrected(kN, 4, 4, 0.5, i, 0), ex[i][0], 1e-9 * kN);
    EXPECT_NEAR(paper::eq18_corrected(kN, 4, 4, 0.5, i, 3), ex[i][3], 1e-9 * kN);
    EXPECT_NEAR(paper::eq19(kN, 4, 4, 0.5, i, 1), ex[i][1], 1e-9 * kN) << "Eq. 19 holds";
    EXPECT_NEAR(d[i][0], ex[i][0], kDiscreteTol);
  }
}

TEST(PaperFormulas, Eq20AsPrintedIsWrong) {
  // tan < 2/Ph: Pv = 4, Ph = 4, tan = 0.25; the end strip is the trapezoid [0, n(1/4 + 1/8)].
  auto ex = paper::widths_2d_exact(kN, 4, 4, 0.25);
  auto d = discrete_widths_2d(4, 4, 0.25);
  EXPECT_GT(paper::eq20(kN, 4, 4, 0.25, 3, 0), paper::eq7(kN, 4, 0.25) + 1) << "wider than the strip";
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(paper::eq20_corrected(kN, 4, 4, 0.25, i, 0), ex[i][0], 1e-9 * kN);
    EXPECT_NEAR(paper::eq20_corrected(kN, 4, 4, 0.25, i, 3), ex[i][3], 1e-9 * kN);
    EXPECT_NEAR(paper::eq21(kN, 4, 4, 0.25, i, 1), ex[i][1], 1e-9 * kN) << "Eq. 21 holds";
    EXPECT_NEAR(d[i][0], ex[i][0], kDiscreteTol);
  }
}

TEST(PaperFormulas, Corrected2dEqualsExactEverywhere) {
  for (int Ph = 1; Ph <= 16; ++Ph)
    for (int Pv = 1; Pv <= 8; ++Pv)
      for (double t : {0.0, 0.05, 0.2, 0.25, 0.5, 0.7, 0.8, 0.9, 1.0, 2.0 / Ph}) {
        if (t > 1) continue;
        auto c = paper::widths_2d_corrected(kN, Pv, Ph, t), ex = paper::widths_2d_exact(kN, Pv, Ph, t);
        for (int i = 0; i < Pv; ++i)
          for (int j = 0; j < Ph; ++j)
            ASSERT_NEAR(c[i][j], ex[i][j], 1e-7 * kN) << Pv << "x" << Ph << " t " << t << " (" << i << "," << j << ")";
      }
}

TEST(PaperFormulas, PrintedAndCorrectedAgreeAtOneSlab) {
  // With Pv = 1 the 2-D formulas reduce to the 1-D ones: Eq. 14-16 printed are then only as wrong as Eq. 1-3.
  for (int Ph : {4, 8, 16})
    for (double t : {0.25, 0.8, 1.0}) {
      auto p2 = paper::widths_2d_printed(kN, 1, Ph, t)[0];
      auto p1 = paper::widths_1d_printed(kN, Ph, t);
      for (int j = 0; j < Ph; ++j) EXPECT_NEAR(p2[j], p1[j], 1e-9 * kN);
    }
}

// ---------------------------------------------------------------- boundaries

TEST(PaperFormulas, BoundaryTanExactly2OverP) {
  for (int P : {2, 4, 8, 16, 32, 64}) {
    double t = 2.0 / P;  // exact in binary
    PartitionOptions o;
    o.ranks = P;
    o.cut_axis = CutAxis::u;
    Partition p = make_partition("1d", cube(t), o);
    EXPECT_EQ(p.pcase, PartitionCase::exact) << "P " << P;
    EXPECT_NEAR(p.modules[0].strip.size(), paper::eq5(kN, t), kDiscreteTol) << "Eq. 5: the triangle is one strip";
    EXPECT_EQ(classify_case(t * (1 + 1e-6), P), PartitionCase::steep);
    EXPECT_EQ(classify_case(t * (1 - 1e-6), P), PartitionCase::shallow);
  }
}

TEST(PaperFormulas, BoundaryTanToZero) {
  for (int P : {1, 3, 8, 64}) {
    for (double t : {1e-3, 1e-9}) {
      std::vector<double> w = paper::widths_1d_printed(kN, P, t);
      EXPECT_EQ(classify_case(t, P), PartitionCase::shallow);
      ASSERT_EQ(w.size(), size_t(P));
      for (double x : w) EXPECT_NEAR(x, kN / P, kN * t) << "P " << P;  // P = 1: Eq. 7's n (1 + t/2)
    }
    // No shear at all: 1d strips are equal widths of the n-column image (plus its halo column).
    std::vector<int> d = discrete_widths_1d(P, 0.0);
    for (int i = 0; i < P; ++i) EXPECT_NEAR(d[i], kN / P, 1.0 + (i == P - 1));
  }
}

TEST(PaperFormulas, BoundaryTan1) {
  for (int P : {3, 5, 8, 32}) {
    EXPECT_EQ(classify_case(1.0, P), PartitionCase::steep);
    std::vector<double> ex = paper::widths_1d_exact(kN, P, 1.0), c = paper::widths_1d_corrected(kN, P, 1.0);
    std::vector<int> d = discrete_widths_1d(P, 1.0);
    for (int i = 0; i < P; ++i) {
      EXPECT_NEAR(c[i], ex[i], 1e-9 * kN);
      EXPECT_NEAR(d[i], ex[i], kDiscreteTol) << "P " << P << " i " << i;
    }
  }
  EXPECT_EQ(classify_case(1.0, 2), PartitionCase::exact) << "P = 2: tan 1 = 2/P";
}

TEST(PaperFormulas, PaperGridChoice) {
  EXPECT_EQ(paper::paper_ph(32, 256), 16);
  EXPECT_EQ(paper::paper_ph(64, 256), 16);
  EXPECT_EQ(paper::paper_ph(16, 256), 16);
  EXPECT_EQ(paper::paper_ph(8, 256), 8);
  EXPECT_EQ(paper::paper_ph(7, 256), 7);
  EXPECT_EQ(paper::paper_ph(12, 128), 6);  // sqrt(128) = 11.3
  EXPECT_EQ(paper::paper_ph(13, 100), 1);  // prime above sqrt(n): one strip of 13 slabs
  EXPECT_EQ(paper::paper_ph(1, 1), 1);
  PartitionOptions o;
  o.ranks = 32;
  Partition p = make_partition("2d", test::sheared_factorization(256, 256, 109, 0.4, 0.1), o);
  EXPECT_EQ(p.grid.cols, 16);
  EXPECT_EQ(p.grid.rows, 2);
}

}  // namespace
}  // namespace sw
