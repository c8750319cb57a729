// paper_formulas.cpp: Eqs. (1)-(8) and (14)-(21) of Lin-Yang-Chung as printed, corrected, and the exact model.
#include "partition/paper_formulas.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "partition/cut_frame.h"

namespace sw::paper {

int paper_ph(int P, int n) {
  int best = 1;  // largest divisor of P with d * d <= n
  for (int d = 1; d <= P; ++d)
    if (P % d == 0 && int64_t(d) * d <= n) best = d;
  return best;
}

int trapezoid_k(int P, double t) { return static_cast<int>(std::floor(P * t / 2 + 1e-12)) - 1; }

// ---------------------------------------------------------------- As printed

// Eq. (1) Lin-Yang-Chung: I_i = n sqrt(2 tan / P), i = 0, P-1.
double eq1(double n, int P, double t) { return n * std::sqrt(2 * t / P); }

// Eq. (2) Lin-Yang-Chung: I_i = n sqrt(2 tan/P)(sqrt(i+1) - sqrt(i)), i = 1..k;
//                          I_i = n sqrt(2 tan/P)(sqrt(P-i) - sqrt(P-1-i)), i = P-k-1..P-2.
double eq2(double n, int P, double t, int i) {
  int k = trapezoid_k(P, t);
  double c = n * std::sqrt(2 * t / P);
  if (i >= 1 && i <= k) return c * (std::sqrt(i + 1.0) - std::sqrt(double(i)));
  return c * (std::sqrt(double(P - i)) - std::sqrt(double(P - 1 - i)));
}

// Eq. (3) Lin-Yang-Chung: I_i = n((k+1)/P + tan/2 + 1 - sqrt(2(k+1) tan / P)), i = k+1, P-k-2.
double eq3(double n, int P, double t) {
  int k = trapezoid_k(P, t);
  return n * ((k + 1.0) / P + 0.5 * t + 1 - std::sqrt(2 * (k + 1.0) * t / P));
}

// Eq. (4) Lin-Yang-Chung: I_i = n/(P-k) (3/2 tan - (k+1)/P tan - 2), i = k+2..P-k-3.
double eq4(double n, int P, double t) {
  int k = trapezoid_k(P, t);
  return n / (P - k) * (1.5 * t - (k + 1.0) / P * t - 2);
}

// Eq. (5) Lin-Yang-Chung: I_i = n tan, i = 0, P-1.
double eq5(double n, double t) { return n * t; }

// Eq. (6) Lin-Yang-Chung: I_i = n/(P-2) (1 - tan), i = 1..P-2.
double eq6(double n, int P, double t) { return n / (P - 2) * (1 - t); }

// Eq. (7) Lin-Yang-Chung: I_i = n (1/P + tan/2), i = 0, P-1.
double eq7(double n, int P, double t) { return n * (1.0 / P + 0.5 * t); }

// Eq. (8) Lin-Yang-Chung: I_i = n/(P-2) (1 - 2/P), i = 1..P-2.
double eq8(double n, int P) { return n / (P - 2) * (1 - 2.0 / P); }

// Eq. (14) Lin-Yang-Chung: I_{i,0} = n sqrt(2 tan/Ph) (i+1)/sqrt(Pv); I_{i,Ph-1} = n sqrt(2 tan/Ph) (Pv-i)/sqrt(Pv).
double eq14(double n, int Pv, int Ph, double t, int i, int j) {
  double c = n * std::sqrt(2 * t / Ph);
  return j == 0 ? c * (i + 1) / std::sqrt(double(Pv)) : c * (Pv - i) / std::sqrt(double(Pv));
}

// Eq. (15) Lin-Yang-Chung: I_{i,j} = Eq. (2) with P = Ph and module j, for every i.
double eq15(double n, int Pv, int Ph, double t, int i, int j) { return eq2(n, Ph, t, j); }

// Eq. (16) Lin-Yang-Chung: I_{i,j} = Eq. (3) with P = Ph, for every i.
double eq16(double n, int Pv, int Ph, double t, int i, int j) { return eq3(n, Ph, t); }

// Eq. (17) Lin-Yang-Chung: I_{i,j} = n/(Ph-k) (3/2 tan - (k+1)/Ph tan - 2).
double eq17(double n, int Pv, int Ph, double t, int i, int j) { return eq4(n, Ph, t); }

// Eq. (18) Lin-Yang-Chung: I_{i,0} = n tan (i+1)/sqrt(Pv); I_{i,Ph-1} = n tan (Pv-i)/sqrt(Pv).
double eq18(double n, int Pv, int Ph, double t, int i, int j) {
  return j == 0 ? n * t * (i + 1) / std::sqrt(double(Pv)) : n * t * (Pv - i) / std::sqrt(double(Pv));
}

// Eq. (19) Lin-Yang-Chung: I_{i,j} = n/(Ph-2) (1 - tan).
double eq19(double n, int Pv, int Ph, double t, int i, int j) { return eq6(n, Ph, t); }

// Eq. (20) Lin-Yang-Chung: I_{i,0} = n (1/Ph + tan/2)(i+1)/sqrt(Pv); I_{i,Ph-1} = n (1/Ph + tan/2)(Pv-i)/sqrt(Pv).
double eq20(double n, int Pv, int Ph, double t, int i, int j) {
  double c = n * (1.0 / Ph + 0.5 * t);
  return j == 0 ? c * (i + 1) / std::sqrt(double(Pv)) : c * (Pv - i) / std::sqrt(double(Pv));
}

// Eq. (21) Lin-Yang-Chung: I_{i,j} = n/(Ph-2) (1 - 2/Ph).
double eq21(double n, int Pv, int Ph, double t, int i, int j) { return eq8(n, Ph); }

namespace {

// The paper's shape labels of the P modules of a 1-D cut (first label wins).
enum class Shape { end, trapezoid, pentagon, rectangle };

std::vector<Shape> shapes(int P, double t) {
  std::vector<Shape> s(P, Shape::rectangle);
  std::vector<bool> set(P, false);
  auto label = [&](int i, Shape sh) {
    if (i >= 0 && i < P && !set[i]) {
      s[i] = sh;
      set[i] = true;
    }
  };
  label(0, Shape::end);
  label(P - 1, Shape::end);
  if (sw::classify_case(t, P) == sw::PartitionCase::steep) {
    int k = trapezoid_k(P, t);
    for (int i = 1; i <= k; ++i) label(i, Shape::trapezoid);
    for (int i = P - k - 1; i <= P - 2; ++i) label(i, Shape::trapezoid);
    label(k + 1, Shape::pentagon);
    label(P - k - 2, Shape::pentagon);
  }
  return s;
}

}  // namespace

std::vector<double> widths_1d_printed(double n, int P, double t) {
  std::vector<double> w(P);
  std::vector<Shape> s = shapes(P, t);
  sw::PartitionCase c = sw::classify_case(t, P);
  for (int i = 0; i < P; ++i) {
    if (c == sw::PartitionCase::steep) {
      switch (s[i]) {
        case Shape::end: w[i] = eq1(n, P, t); break;
        case Shape::trapezoid: w[i] = eq2(n, P, t, i); break;
        case Shape::pentagon: w[i] = eq3(n, P, t); break;
        case Shape::rectangle: w[i] = eq4(n, P, t); break;
      }
    } else if (c == sw::PartitionCase::exact) {
      w[i] = s[i] == Shape::end ? eq5(n, t) : eq6(n, P, t);
    } else {
      w[i] = s[i] == Shape::end ? eq7(n, P, t) : eq8(n, P);
    }
  }
  return w;
}

std::vector<std::vector<double>> widths_2d_printed(double n, int Pv, int Ph, double t) {
  std::vector<std::vector<double>> w(Pv, std::vector<double>(Ph));
  std::vector<Shape> s = shapes(Ph, t);
  sw::PartitionCase c = sw::classify_case(t, Ph);
  for (int i = 0; i < Pv; ++i)
    for (int j = 0; j < Ph; ++j) {
      if (c == sw::PartitionCase::steep) {
        switch (s[j]) {
          case Shape::end: w[i][j] = eq14(n, Pv, Ph, t, i, j); break;
          case Shape::trapezoid: w[i][j] = eq15(n, Pv, Ph, t, i, j); break;
          case Shape::pentagon: w[i][j] = eq16(n, Pv, Ph, t, i, j); break;
          case Shape::rectangle: w[i][j] = eq17(n, Pv, Ph, t, i, j); break;
        }
      } else if (c == sw::PartitionCase::exact) {
        w[i][j] = s[j] == Shape::end ? eq18(n, Pv, Ph, t, i, j) : eq19(n, Pv, Ph, t, i, j);
      } else {
        w[i][j] = s[j] == Shape::end ? eq20(n, Pv, Ph, t, i, j) : eq21(n, Pv, Ph, t, i, j);
      }
    }
  return w;
}

// ---------------------------------------------------------------- Corrected

// Eq. (3) Lin-Yang-Chung; corrected: the pentagon runs from U_{k+1} = n sqrt(2(k+1)t/P) (end of the
// triangle part) to U_{k+2} = n((k+2)/P + t/2) (area (k+2)n^2/P reached in the rectangle part), so
//   I = n((k+2)/P + t/2 - sqrt(2(k+1)t/P));
// when P = 2k+3 the single middle module spans both kinks: I = n(1+t) - 2 U_{k+1}.
double eq3_corrected(double n, int P, double t) {
  int k = trapezoid_k(P, t);
  double lo = n * std::sqrt(2 * (k + 1.0) * t / P);  // U_{k+1}
  if (P == 2 * k + 3) return n * (1 + t) - 2 * lo;
  return n * ((k + 2.0) / P + 0.5 * t) - lo;
}

// Eq. (4) Lin-Yang-Chung; corrected: a full-height strip of area n^2/P is n/P wide.
double eq4_corrected(double n, int P) { return n / P; }

// Eq. (7) Lin-Yang-Chung; corrected for P = 1 (both ends are the same module): n(1 + t).
double eq7_corrected(double n, int P, double t) { return P == 1 ? n * (1 + t) : eq7(n, P, t); }

namespace {

// Slab i (from the top) width inside a left-side strip [a, b] with b <= n: the width at the slab's
// bottom level, where the area above it is (i+1)/Pv of the strip's:
//   area above level kappa = integral_kappa^n (b - kt) dk  =>  w = sqrt(max(0, b - nt)^2 + 2 t A),
// capped by the strip width b - a (below the cap's start every slice spans the strip).
double left_slab_width(double n, double t, double a, double b, double A) {
  double top = std::max(0.0, b - n * t);  // width of the top slice inside the strip
  return std::min(b - a, std::sqrt(top * top + 2 * t * A));
}

}  // namespace

// Eq. (14) Lin-Yang-Chung; corrected: the triangle's slab widths grow with the square root of the
// area above them, I_{i,0} = n sqrt(2t(i+1)/(Ph Pv)), not linearly in (i+1).
double eq14_corrected(double n, int Pv, int Ph, double t, int i, int j) {
  int m = j == 0 ? i + 1 : Pv - i;  // slabs from the apex
  return n * std::sqrt(2 * t * m / (double(Ph) * Pv));
}

// Eq. (15) Lin-Yang-Chung; corrected: min(strip width, n sqrt(2t(i+1)/(Ph Pv))).
double eq15_corrected(double n, int Pv, int Ph, double t, int i, int j) {
  int m = j < Ph / 2.0 ? i + 1 : Pv - i;
  return std::min(eq15(n, Pv, Ph, t, i, j), n * std::sqrt(2 * t * m / (double(Ph) * Pv)));
}

// Eq. (16) Lin-Yang-Chung; corrected: min(Eq. 3 corrected, sqrt((U_{k+2} - nt)^2 + 2t(i+1)n^2/(Ph Pv))).
double eq16_corrected(double n, int Pv, int Ph, double t, int i, int j) {
  int k = trapezoid_k(Ph, t);
  if (Ph == 2 * k + 3) return widths_2d_exact(n, Pv, Ph, t)[i][j];  // the hexagon
  int m = j < Ph / 2.0 ? i + 1 : Pv - i;
  double b = n * ((k + 2.0) / Ph + 0.5 * t), a = n * std::sqrt(2 * (k + 1.0) * t / Ph);
  return left_slab_width(n, t, a, b, m * n * n / (double(Ph) * Pv));
}

// Eq. (17) Lin-Yang-Chung; corrected: n/Ph for every slab.
double eq17_corrected(double n, int Pv, int Ph, double t, int i, int j) { return n / Ph; }

// Eq. (18) Lin-Yang-Chung; corrected: n t sqrt((i+1)/Pv) (Eq. 14 corrected at t = 2/Ph).
double eq18_corrected(double n, int Pv, int Ph, double t, int i, int j) {
  int m = j == 0 ? i + 1 : Pv - i;
  return n * t * std::sqrt(double(m) / Pv);
}

// Eq. (20) Lin-Yang-Chung; corrected: the end trapezoid [0, U_1], U_1 = n(1/Ph + t/2), has a top width
// U_1 - nt = n(1/Ph - t/2), so I_{i,0} = n sqrt((1/Ph - t/2)^2 + 2t(i+1)/(Ph Pv)) (= U_1 at i = Pv-1).
double eq20_corrected(double n, int Pv, int Ph, double t, int i, int j) {
  if (Ph == 1) return widths_2d_exact(n, Pv, Ph, t)[i][j];  // one strip: the whole parallelogram
  int m = j == 0 ? i + 1 : Pv - i;
  double top = 1.0 / Ph - 0.5 * t;
  return n * std::sqrt(top * top + 2 * t * m / (double(Ph) * Pv));
}

std::vector<double> widths_1d_corrected(double n, int P, double t) {
  std::vector<double> w(P);
  std::vector<Shape> s = shapes(P, t);
  sw::PartitionCase c = sw::classify_case(t, P);
  for (int i = 0; i < P; ++i) {
    if (c == sw::PartitionCase::steep) {
      switch (s[i]) {
        case Shape::end: w[i] = eq1(n, P, t); break;
        case Shape::trapezoid: w[i] = eq2(n, P, t, i); break;
        case Shape::pentagon: w[i] = eq3_corrected(n, P, t); break;
        case Shape::rectangle: w[i] = eq4_corrected(n, P); break;
      }
    } else if (c == sw::PartitionCase::exact) {
      w[i] = s[i] == Shape::end ? eq5(n, t) : eq6(n, P, t);
    } else {
      w[i] = s[i] == Shape::end ? eq7_corrected(n, P, t) : eq8(n, P);
    }
  }
  return w;
}

std::vector<std::vector<double>> widths_2d_corrected(double n, int Pv, int Ph, double t) {
  std::vector<std::vector<double>> w(Pv, std::vector<double>(Ph));
  std::vector<Shape> s = shapes(Ph, t);
  sw::PartitionCase c = sw::classify_case(t, Ph);
  for (int i = 0; i < Pv; ++i)
    for (int j = 0; j < Ph; ++j) {
      if (c == sw::PartitionCase::steep) {
        switch (s[j]) {
          case Shape::end: w[i][j] = eq14_corrected(n, Pv, Ph, t, i, j); break;
          case Shape::trapezoid: w[i][j] = eq15_corrected(n, Pv, Ph, t, i, j); break;
          case Shape::pentagon: w[i][j] = eq16_corrected(n, Pv, Ph, t, i, j); break;
          case Shape::rectangle: w[i][j] = eq17_corrected(n, Pv, Ph, t, i, j); break;
        }
      } else if (c == sw::PartitionCase::exact) {
        w[i][j] = s[j] == Shape::end ? eq18_corrected(n, Pv, Ph, t, i, j) : eq19(n, Pv, Ph, t, i, j);
      } else {
        w[i][j] = s[j] == Shape::end ? eq20_corrected(n, Pv, Ph, t, i, j) : eq21(n, Pv, Ph, t, i, j);
      }
    }
  return w;
}

// ---------------------------------------------------------------- Exact model

double cut_position(double n, double t, double fraction) {
  double a = std::clamp(fraction, 0.0, 1.0) * n * n;  // area to the left of the cut
  if (a <= 0.5 * n * n * t) return std::sqrt(2 * a * t);                    // left triangle
  if (a <= n * n * (1 - 0.5 * t)) return a / n + 0.5 * n * t;               // full-height part
  return n * (1 + t) - std::sqrt(std::max(0.0, 2 * (n * n - a) * t));      // right triangle
}

std::vector<double> widths_1d_exact(double n, int P, double t) {
  std::vector<double> w(P);
  for (int i = 0; i < P; ++i) w[i] = cut_position(n, t, double(i + 1) / P) - cut_position(n, t, double(i) / P);
  return w;
}

namespace {

// Width of strip [a, b] at level k: h(k) = min(b, kt + n) - max(a, kt), >= 0.
double level_width(double n, double t, double a, double b, double k) {
  return std::max(0.0, std::min(b, k * t + n) - std::max(a, k * t));
}

// Levels kappa_0 = n > kappa_1 > ... > kappa_Pv = 0 splitting strip [a, b] into Pv slabs of equal
// area, counted from the top. h is piecewise linear in k (breaks where kt or kt + n meets a or b),
// so on each piece the area from its top level down by d is h2 d - beta d^2 / 2: a quadratic solved in
// closed form, d = 2 rem / (h2 + sqrt(h2^2 - 2 beta rem)).
std::vector<double> slab_levels(double n, double t, double a, double b, int Pv) {
  std::vector<double> br{0.0, n};
  if (t > 0)
    for (double x : {a / t, b / t, (a - n) / t, (b - n) / t})
      if (x > 0 && x < n) br.push_back(x);
  std::sort(br.begin(), br.end());
  std::vector<double> piece_area(br.size() - 1);
  double total = 0;
  for (size_t p = 0; p + 1 < br.size(); ++p) {
    double h1 = level_width(n, t, a, b, br[p]), h2 = level_width(n, t, a, b, br[p + 1]);
    piece_area[p] = 0.5 * (h1 + h2) * (br[p + 1] - br[p]);
    total += piece_area[p];
  }
  std::vector<double> lv(Pv + 1, 0.0);
  lv[0] = n;
  lv[Pv] = 0;
  for (int m = 1; m < Pv; ++m) {
    double rem = total * m / Pv;  // area above the level
    int p = static_cast<int>(br.size()) - 2;
    while (p > 0 && rem > piece_area[p]) rem -= piece_area[p--];
    double k2 = br[p + 1], k1 = br[p];
    double h2 = level_width(n, t, a, b, k2), h1 = level_width(n, t, a, b, k1);
    double beta = (k2 > k1) ? (h2 - h1) / (k2 - k1) : 0.0;  // dh/dk on the piece
    double disc = std::max(0.0, h2 * h2 - 2 * beta * rem);
    double d = (h2 + std::sqrt(disc)) > 0 ? 2 * rem / (h2 + std::sqrt(disc)) : 0.0;
    lv[m] = std::clamp(k2 - d, k1, k2);
  }
  return lv;
}

}  // namespace

std::vector<std::vector<double>> widths_2d_exact(double n, int Pv, int Ph, double t) {
  std::vector<std::vector<double>> w(Pv, std::vector<double>(Ph));
  for (int j = 0; j < Ph; ++j) {
    double a = cut_position(n, t, double(j) / Ph), b = cut_position(n, t, double(j + 1) / Ph);
    std::vector<double> lv = slab_levels(n, t, a, b, Pv);
    for (int i = 0; i < Pv; ++i) {
      double hi = lv[i], lo = lv[i + 1];  // slab i spans levels [lo, hi]
      // Union over the slab's slices of [max(a, kt), min(b, kt + n)): both ends grow with k.
      w[i][j] = std::max(0.0, std::min(b, hi * t + n) - std::max(a, lo * t));
    }
  }
  return w;
}

}  // namespace sw::paper
