// paper_formulas.h: Lin-Yang-Chung's closed forms (Eqs. 1-8, 14-21) as printed, and corrected.
//
// Model (the paper's, sec. 3.1): an n x n x n volume sheared by t = tan(theta),
// seen as one scanline: the parallelogram {(u, k): 0 <= k <= n, kt <= u < kt + n}
// of area n^2 and width n (1 + t). I_i is the width of the partial intermediate
// image of module M_i when the parallelogram is cut at u = U_1 < ... < U_{P-1}
// into P strips of area n^2 / P. For 2d (sec. 4.1), strip j (of Ph) is cut along
// k into Pv slabs of equal area; I_{i,j} is the width of slab i's partial image
// inside strip j, the union over its slices of [max(U_j, kt), min(U_{j+1}, kt + n)).
// Slab index i runs from the top (k = n) down, which is the printed convention:
// for j = 0 it is the narrow apex end ((i+1) in Eq. 14), for j = Ph-1 the wide end.
//
// These are used to check the numeric cuts (which are exact for any volume) and
// in the report; they are not what the partitioner uses. docs/partition.md lists
// the corrections and the test that shows each disagreement.
#pragma once

#include <vector>

namespace sw::paper {

// Algorithm 2D-partition step 2: P = Ph x Pv with Ph the largest divisor of P
// with Ph <= sqrt(n) (at least 1).
int paper_ph(int P, int n);

// k = floor(P tan(theta) / 2) - 1: the number of trapezoids on each side in Case 1.
int trapezoid_k(int P, double t);

// ---------------------------------------------------------------- As printed
// Case 1 (t > 2/P)
double eq1(double n, int P, double t);          // I_0 = I_{P-1} = n sqrt(2t/P)
double eq2(double n, int P, double t, int i);   // trapezoids: n sqrt(2t/P)(sqrt(i+1)-sqrt(i)) | (sqrt(P-i)-sqrt(P-1-i))
double eq3(double n, int P, double t);          // pentagons: n((k+1)/P + t/2 + 1 - sqrt(2(k+1)t/P))
double eq4(double n, int P, double t);          // rectangles: n/(P-k) (3t/2 - (k+1)t/P - 2)
// Case 2 (t = 2/P)
double eq5(double n, double t);                 // I_0 = I_{P-1} = n t
double eq6(double n, int P, double t);          // n/(P-2) (1 - t)
// Case 3 (t < 2/P)
double eq7(double n, int P, double t);          // I_0 = I_{P-1} = n (1/P + t/2)
double eq8(double n, int P);                    // n/(P-2) (1 - 2/P)
// 2d, i = slab (from the top), j = strip
double eq14(double n, int Pv, int Ph, double t, int i, int j);  // j = 0 | Ph-1: n sqrt(2t/Ph) (i+1)/sqrt(Pv) | (Pv-i)/sqrt(Pv)
double eq15(double n, int Pv, int Ph, double t, int i, int j);  // = Eq. 2 with P = Ph (independent of i)
double eq16(double n, int Pv, int Ph, double t, int i, int j);  // = Eq. 3 with P = Ph
double eq17(double n, int Pv, int Ph, double t, int i, int j);  // = Eq. 4 with P = Ph
double eq18(double n, int Pv, int Ph, double t, int i, int j);  // n t (i+1)/sqrt(Pv) | (Pv-i)/sqrt(Pv)
double eq19(double n, int Pv, int Ph, double t, int i, int j);  // = Eq. 6 with P = Ph
double eq20(double n, int Pv, int Ph, double t, int i, int j);  // n (1/Ph + t/2) (i+1)/sqrt(Pv) | (Pv-i)/sqrt(Pv)
double eq21(double n, int Pv, int Ph, double t, int i, int j);  // = Eq. 8 with P = Ph

// Widths of all P modules, each by the equation the paper's case analysis
// assigns to it (labels that overlap, e.g. t = 1 with P even, take the first of:
// ends, trapezoids, pentagons, rectangles).
std::vector<double> widths_1d_printed(double n, int P, double t);
// [i][j], i = slab from the top, by the same labelling with P = Ph.
std::vector<std::vector<double>> widths_2d_printed(double n, int Pv, int Ph, double t);

// ---------------------------------------------------------------- Corrected
// Eq. (3) corrected: n((k+2)/P + t/2 - sqrt(2(k+1)t/P)) when the two pentagons are
// distinct (P >= 2k+4); when P = 2k+3 the one middle module is a hexagon of width
// n(1+t) - 2n sqrt(2(k+1)t/P).
double eq3_corrected(double n, int P, double t);
// Eq. (4) corrected: n/P.
double eq4_corrected(double n, int P);
// Eq. (7) at P = 1: the one module is the whole image, n(1+t).
double eq7_corrected(double n, int P, double t);
// Eq. (14) corrected: n sqrt(2t(i+1)/(Ph Pv)) for j = 0, n sqrt(2t(Pv-i)/(Ph Pv)) for j = Ph-1.
double eq14_corrected(double n, int Pv, int Ph, double t, int i, int j);
// Eq. (15) corrected: min(Eq. 15, n sqrt(2t(i+1)/(Ph Pv))) (mirrored: Pv-i): slabs inside the
// strip's top triangle are narrower than the strip.
double eq15_corrected(double n, int Pv, int Ph, double t, int i, int j);
// Eq. (16) corrected: min(w, sqrt((U - nt)^2 + 2t(i+1)n^2/(Ph Pv))), w = Eq. 3 corrected,
// U - nt = n((k+2)/Ph - t/2) (mirrored: Pv-i); the hexagon (Ph = 2k+3) has no closed form
// here and uses the exact model.
double eq16_corrected(double n, int Pv, int Ph, double t, int i, int j);
// Eq. (17) corrected: n/Ph.
double eq17_corrected(double n, int Pv, int Ph, double t, int i, int j);
// Eq. (18) corrected: n t sqrt((i+1)/Pv) | n t sqrt((Pv-i)/Pv).
double eq18_corrected(double n, int Pv, int Ph, double t, int i, int j);
// Eq. (20) corrected: n sqrt((1/Ph - t/2)^2 + 2t(i+1)/(Ph Pv)) | (Pv-i).
double eq20_corrected(double n, int Pv, int Ph, double t, int i, int j);

// Corrected widths of all modules (1d) and slabs (2d), by the same labels.
std::vector<double> widths_1d_corrected(double n, int P, double t);
std::vector<std::vector<double>> widths_2d_corrected(double n, int Pv, int Ph, double t);

// ---------------------------------------------------------------- Exact model
// Equal-area cut of the parallelogram: the u with area(u' < u) = fraction * n^2.
//   a <= n^2 t/2:          u = sqrt(2 a t)
//   a <= n^2 (1 - t/2):    u = a/n + n t/2
//   otherwise:             u = n(1+t) - sqrt(2 (n^2 - a) t)
double cut_position(double n, double t, double fraction);
// Widths from the exact cuts (every case, any P).
std::vector<double> widths_1d_exact(double n, int P, double t);
// Slab widths inside each strip from the exact piecewise-quadratic area in k, [i][j].
std::vector<std::vector<double>> widths_2d_exact(double n, int Pv, int Ph, double t);

}  // namespace sw::paper
