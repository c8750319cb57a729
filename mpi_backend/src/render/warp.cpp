// warp.cpp: bilinear affine warp from the intermediate image to the final image.
#include "render/warp.h"

#include "render/simd.h"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace sw {

namespace {

// Columns c of row r whose intermediate coordinate along one axis, x(c) = slope*c + at0,
// can fall in (lo - 1, hi): a conservative range, refined by the per-pixel test.
void column_range(double slope, double at0, double lo, double hi, int width, int* c0, int* c1) {
  if (std::fabs(slope) < 1e-300) {
    if (at0 > lo - 1 && at0 < hi) return;  // every column
    *c0 = 0;
    *c1 = 0;
    return;
  }
  double a = (lo - 1 - at0) / slope, b = (hi - at0) / slope;
  if (a > b) std::swap(a, b);
  double lo_c = std::max<double>(*c0, std::floor(a) - 1), hi_c = std::min<double>(*c1, std::ceil(b) + 1);
  *c0 = static_cast<int>(std::max<double>(lo_c, 0));
  *c1 = static_cast<int>(std::min<double>(hi_c, width));
  if (*c1 < *c0) *c1 = *c0;
}

// Where warped pixels go. ImageRows writes into a final image and leaves pixels
// it does not compute untouched; a span sink (warp_owned_spans) packs each row's
// owned pixels back to back, so it is handed every pixel of the span, zero included.
struct ImageRows {
  static constexpr bool kWritesEverySpanPixel = false;
  Image& out;
  float* row(int r, int c0, int /*c1*/) { return out.pixel(c0, r); }
  void done() {}
};

struct SpanRows {
  static constexpr bool kWritesEverySpanPixel = true;
  std::vector<uint8_t>& out;
  float* row(int r, int c0, int c1) {
    const WarpSpan s{r, c0, c1};
    const size_t at = out.size();
    out.resize(at + sizeof s + size_t(c1 - c0) * 4 * sizeof(float));
    std::memcpy(out.data() + at, &s, sizeof s);
    last = at;
    return reinterpret_cast<float*>(out.data() + at + sizeof s);
  }
  // Drops the all-zero pixels at both ends of the span just written (the whole
  // span when nothing is visible): zero bits change nothing where they land, so
  // an empty share sends no byte. Only exact zero bits count (-0 is kept).
  void done() {
    WarpSpan s;
    std::memcpy(&s, out.data() + last, sizeof s);
    const uint8_t* px = out.data() + last + sizeof s;
    constexpr size_t P = 4 * sizeof(float);
    auto zero = [&](int c) {
      static const uint8_t kZero[P] = {};
      return std::memcmp(px + size_t(c - s.c0) * P, kZero, P) == 0;
    };
    int a = s.c0, b = s.c1;
    while (a < b && zero(a)) ++a;
    while (b > a && zero(b - 1)) --b;
    if (a == b) {
      out.resize(last);
      return;
    }
    if (a > s.c0) std::memmove(out.data() + last + sizeof s, px + size_t(a - s.c0) * P, size_t(b - a) * P);
    const WarpSpan t{s.row, a, b};
    std::memcpy(out.data() + last, &t, sizeof t);
    out.resize(last + sizeof t + size_t(b - a) * P);
  }
  size_t last = 0;  // offset of the span being written
};

// True when final pixel c of the row is owned: exactly the per-pixel test the
// warp applies (the same expression for u and v as the pixel loop).
inline bool owned_at(const Affine2& ifi, const WarpOwnership& own, double u_row, double v_row, int c) {
  const double x = own.axis == 0 ? ifi.a * (c + 0.5) + u_row : ifi.c * (c + 0.5) + v_row;
  const double at = std::floor(x);
  return at >= own.begin && at < own.end;
}

// Narrows [c0, c1) to its owned columns. floor(u(c)) is monotone in c (u is
// linear in c and rounding keeps the order), so the owned columns of a row
// are one interval: its ends are found by bisection with the exact test.
void owned_columns(const Affine2& ifi, const WarpOwnership& own, double u_row, double v_row, int* c0, int* c1) {
  const double slope = own.axis == 0 ? ifi.a : ifi.c;
  auto below = [&](int c) {  // c lies before the owned interval (in the direction of increasing c)
    const double x = own.axis == 0 ? ifi.a * (c + 0.5) + u_row : ifi.c * (c + 0.5) + v_row;
    const double at = std::floor(x);
    return slope >= 0 ? at < own.begin : at >= own.end;
  };
  auto inside_or_below = [&](int c) { return below(c) || owned_at(ifi, own, u_row, v_row, c); };
  int lo = *c0, hi = *c1;  // first c not below: in [lo, hi]
  while (lo < hi) {
    const int m = lo + (hi - lo) / 2;
    if (below(m)) lo = m + 1;
    else hi = m;
  }
  int a = lo, b = *c1;  // first c past the interval: in [a, c1]
  while (a < b) {
    const int m = a + (b - a) / 2;
    if (inside_or_below(m)) a = m + 1;
    else b = m;
  }
  *c0 = lo;
  *c1 = std::max(lo, a);
}

template <int C, class Rows>
void warp_impl(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own, Rows&& dest,
               int row_begin, int row_end, int width, int height) {
  const Affine2 ifi = f.image_from_intermediate.inverse();  // intermediate_from_image
  const int w = inter.width, h = inter.height;
  const double u_lo = inter.u0, u_hi = inter.u0 + w, v_lo = inter.v0, v_hi = inter.v0 + h;
  const bool owns_all = own.begin == INT_MIN && own.end == INT_MAX;
  const sample_t<C> zero = {};
  row_end = std::min(row_end, height);
  for (int r = std::max(row_begin, 0); r < row_end; ++r) {
    // u(c) = a*(c+0.5) + [b*(r+0.5) + e], the bracket once per row: every
    // renderer and rank evaluates exactly this expression for pixel (c, r).
    const double u_row = ifi.b * (r + 0.5) + ifi.e, v_row = ifi.d * (r + 0.5) + ifi.f;
    int c0 = 0, c1 = width;
    column_range(ifi.a, ifi.a * 0.5 + u_row, u_lo, u_hi, width, &c0, &c1);
    column_range(ifi.c, ifi.c * 0.5 + v_row, v_lo, v_hi, width, &c0, &c1);
    if (!owns_all) owned_columns(ifi, own, u_row, v_row, &c0, &c1);
    if (c0 >= c1) continue;
    float* o = dest.row(r, c0, c1);
    for (int c = c0; c < c1; ++c, o += 4) {
      const double u = ifi.a * (c + 0.5) + u_row, v = ifi.c * (c + 0.5) + v_row;
      const double fu_floor = std::floor(u), fv_floor = std::floor(v);
      // Local pixel indices and weights.
      const int x0 = static_cast<int>(fu_floor) - inter.u0, y0 = static_cast<int>(fv_floor) - inter.v0;
      if (x0 < -1 || x0 >= w || y0 < -1 || y0 >= h) {
        if constexpr (Rows::kWritesEverySpanPixel) std::memset(o, 0, 4 * sizeof(float));
        continue;
      }
      const float tx = static_cast<float>(u - fu_floor), ty = static_cast<float>(v - fv_floor);
      sample_t<C> p00, p10, p01, p11;
      if (x0 >= 0 && y0 >= 0 && x0 + 1 < w && y0 + 1 < h) {  // interior: no per-tap test
        const float* q0 = inter.row(y0) + size_t(x0) * C;
        const float* q1 = q0 + size_t(w) * C;
        p00 = load_sample<C>(q0);
        p10 = load_sample<C>(q0 + C);
        p01 = load_sample<C>(q1);
        p11 = load_sample<C>(q1 + C);
      } else {
        auto tap = [&](int x, int y) { return (x < 0 || x >= w || y < 0 || y >= h) ? zero : load_sample<C>(inter.row(y) + size_t(x) * C); };
        p00 = tap(x0, y0);
        p10 = tap(x0 + 1, y0);
        p01 = tap(x0, y0 + 1);
        p11 = tap(x0 + 1, y0 + 1);
      }
      const sample_t<C> acc = (1 - ty) * ((1 - tx) * p00 + tx * p10) + ty * ((1 - tx) * p01 + tx * p11);
      const float a = std::clamp(acc[C - 1], 0.0f, 1.0f);
      // Shaded colour can exceed alpha (specular): clamp to a valid premultiplied value,
      // clamp(x, 0, a) = x < 0 ? 0 : (a < x ? a : x) lane by lane (std::clamp's order, so
      // NaN stays NaN), all four channels in one vector instead of a scalar chain each.
      const v4 zero = {}, alpha = zero + a;
      v4 colour;
      if constexpr (C == 2) colour = zero + acc[0];
      else colour = acc;
      v4 px = colour < zero ? zero : (alpha < colour ? alpha : colour);
      px[3] = a;
      std::memcpy(o, &px, sizeof px);
    }
    dest.done();
  }
}

}  // namespace

void warp_intermediate(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own,
                       Image& out, int row_begin, int row_end) {
  if (inter.channels == 2)
    warp_impl<2>(inter, f, own, ImageRows{out}, row_begin, row_end, out.width, out.height);
  else
    warp_impl<4>(inter, f, own, ImageRows{out}, row_begin, row_end, out.width, out.height);
}

void warp_owned_spans(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own, int width,
                      int height, int row_begin, int row_end, std::vector<uint8_t>* out) {
  if (inter.channels == 2)
    warp_impl<2>(inter, f, own, SpanRows{*out}, row_begin, row_end, width, height);
  else
    warp_impl<4>(inter, f, own, SpanRows{*out}, row_begin, row_end, width, height);
}

}  // namespace sw
