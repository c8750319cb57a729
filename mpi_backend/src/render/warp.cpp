// warp.cpp: bilinear affine warp from the intermediate image to the final image.
#include "render/warp.h"

#include "render/simd.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <type_traits>
#include <utility>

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

// n pixels (4 floats each) set to +0. A store loop, not memset: the rows' pieces are a
// few KiB, where glibc's memset takes rep stosb (callgrind counts that a byte at a time).
__attribute__((optimize("no-tree-loop-distribute-patterns"))) void zero_pixels(float* p, size_t n) {
#if defined(__AVX__)
  const __m256 z = _mm256_setzero_ps();
  size_t i = 0;
  for (; i + 2 <= n; i += 2) _mm256_storeu_ps(p + 4 * i, z);
  if (i < n) _mm_storeu_ps(p + 4 * i, _mm_setzero_ps());
#else
  std::memset(p, 0, n * 4 * sizeof(float));
#endif
}

// The sink of warp_whole_image: every pixel of every row written, the ones the warp
// does not compute set to zero.
struct WholeImageRows {
  static constexpr bool kWritesEverySpanPixel = true;
  Image& out;
  float* row(int r, int c0, int c1) {
    float* p = out.pixel(0, r);
    zero_pixels(p, size_t(c0));
    zero_pixels(p + size_t(c1) * 4, size_t(out.width - c1));
    return p + size_t(c0) * 4;
  }
  void zero_rows(int r0, int r1) {
    if (r1 > r0) zero_pixels(out.pixel(0, r0), size_t(r1 - r0) * out.width);
  }
  void done() {}
};

template <class Rows>
constexpr bool fills_image() {
  if constexpr (std::is_same_v<std::decay_t<Rows>, WholeImageRows>) return true;
  else return false;
}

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

// The row of floats the 8-bit sinks below hand to the warp: it stays in L1, and
// leaves converted (rgba8_from_pixels) but for the zero bits at both ends, which
// SpanRows trims too.
struct FloatRow {
  std::vector<float>& px;  // the row's float pixels
  int r = 0, c0 = 0, c1 = 0;
  float* row(int r_, int c0_, int c1_) {
    r = r_, c0 = c0_, c1 = c1_;
    if (px.size() < size_t(c1 - c0) * 4) px.resize(size_t(c1 - c0) * 4);
    return px.data();
  }
  // The row's columns [a, b) without the +0 pixels at both ends (a == b: none left).
  std::pair<int, int> content() const {
    constexpr size_t P = 4 * sizeof(float);
    auto zero = [&](int c) {
      static const uint8_t kZero[P] = {};
      return std::memcmp(px.data() + size_t(c - c0) * 4, kZero, P) == 0;
    };
    int a = c0, b = c1;
    while (a < b && zero(a)) ++a;
    while (b > a && zero(b - 1)) --b;
    return {a, b};
  }
  const float* at(int c) const { return px.data() + size_t(c - c0) * 4; }
};

// The span sink of warp_owned_rgba8_spans: the bytes of SpanRows' float stream
// converted span by span, without that stream (16 bytes a pixel written after the
// resize's zero fill, then read again: 12 MiB of traffic a 512x512 frame).
struct Rgba8SpanRows : FloatRow {
  static constexpr bool kWritesEverySpanPixel = true;
  std::vector<uint8_t>& out;
  const Vec3* background;
  void done() {
    const auto [a, b] = content();
    if (a == b) return;
    const WarpSpan s{r, a, b};
    const size_t at_byte = out.size(), n = size_t(b - a);
    out.resize(at_byte + sizeof s + 4 * n);
    std::memcpy(out.data() + at_byte, &s, sizeof s);
    rgba8_from_pixels(at(a), n, background, out.data() + at_byte + sizeof s);
  }
};

// The sink of warp_owned_rgba8: each row's owned pixels converted straight into the
// 8-bit frame (a +0 pixel converts to the background value the frame holds there already).
struct Rgba8FrameRows : FloatRow {
  static constexpr bool kWritesEverySpanPixel = true;
  uint8_t* frame;
  int width;
  const Vec3* background;
  void done() {
    const auto [a, b] = content();
    if (a < b) rgba8_from_pixels(at(a), size_t(b - a), background, frame + (size_t(r) * width + a) * 4);
  }
};

// x(c) = slope * (c + 0.5) + x_row: the intermediate coordinate of final pixel c
// of a row (x_row holds the row's part). One rounding where the machine fuses
// multiply-add (what the compiler made of this expression before it was written
// out), two elsewhere; every caller in a build (the pixel loops, the scalar and
// the vector ones, and the ownership bisection) uses exactly this.
inline double coord_at(double slope, int c, double x_row) {
#if defined(__FMA__)
  return std::fma(slope, c + 0.5, x_row);
#else
  return slope * (c + 0.5) + x_row;
#endif
}

// a * b + c lane by lane, fused where the machine has FMA (as coord_at).
template <class V>
inline V mul_add(V a, V b, V c) {
#if defined(__FMA__)
  if constexpr (sizeof(V) == 16) {
    return (V)_mm_fmadd_ps((__m128)a, (__m128)b, (__m128)c);
  } else {
    V r;
    for (size_t l = 0; l < sizeof(V) / sizeof(float); ++l) r[l] = std::fma(a[l], b[l], c[l]);
    return r;
  }
#else
  return a * b + c;
#endif
}

// The first c in [lo, hi] where the monotone predicate `before` (true, then false)
// is false. `guess` (any value) is tried first: right, it costs two tests; wrong,
// the search bisects what is left.
template <class P>
int first_not(P before, int lo, int hi, double guess) {
  const int g = !(guess >= lo) ? lo : guess > hi ? hi : static_cast<int>(guess);  // NaN: lo
  const bool g_before = g < hi && before(g);
  if (g_before) lo = g + 1;
  else if (g == lo || before(g - 1)) return g;
  else hi = g - 1;
  while (lo < hi) {
    const int m = lo + (hi - lo) / 2;
    if (before(m)) lo = m + 1;
    else hi = m;
  }
  return lo;
}

// Narrows [c0, c1) to the columns whose floor(x(c)) lies in [begin, end). x(c) is
// linear in c and rounding keeps the order, so floor(x(c)) is monotone and the
// columns are one interval. Its ends are where x(c) crosses begin and end (the
// guesses), checked with the exact test, so the interval is the per-pixel test's.
void columns_with_floor_in(double slope, double x_row, double begin, double end, int* c0, int* c1) {
  const bool up = slope >= 0;
  auto below = [&](int c) {  // c lies before the interval (in the direction of increasing c)
    const double at = std::floor(coord_at(slope, c, x_row));
    return up ? at < begin : at >= end;
  };
  auto inside_or_below = [&](int c) {
    const double at = std::floor(coord_at(slope, c, x_row));
    return (up ? at < begin : at >= end) || (at >= begin && at < end);
  };
  // x(c) = begin (end) at c = (begin - x_row) / slope - 0.5: the first column past it.
  auto crossing = [&](double x) { return std::ceil((x - x_row) / slope - 0.5); };
  const int lo = first_not(below, *c0, *c1, crossing(up ? begin : end));
  const int hi = first_not(inside_or_below, lo, *c1, crossing(up ? end : begin));
  *c0 = lo;
  *c1 = std::max(lo, hi);
}

// The premultiplied RGBA of a bilinear sample: alpha clamped to [0, 1], colour to
// [0, alpha] (shaded colour can exceed alpha: specular). clamp(x, 0, a) is
// x < 0 ? 0 : (a < x ? a : x) lane by lane (std::clamp's order, so NaN stays NaN);
// grey is replicated to RGB. The vector kernel below computes the same bits.
template <int C>
inline v4 clamped_rgba(sample_t<C> acc) {
  const float a = std::clamp(acc[C - 1], 0.0f, 1.0f);
  const v4 zero = {}, alpha = zero + a;
  v4 colour;
  if constexpr (C == 2) colour = zero + acc[0];
  else colour = acc;
  v4 px = colour < zero ? zero : (alpha < colour ? alpha : colour);
  px[3] = a;
  return px;
}

// Final pixels [c, c_end) of a row, one at a time, with the tap tests: the row's
// ends, where a pixel may read outside the intermediate window (those taps read
// as transparent; pixels with no tap inside are left alone, or zeroed when
// `zero_outside`). Also the whole row where no vector kernel is built.
template <int C>
void warp_pixels_scalar(const IntermediateImage& inter, const Affine2& ifi, double u_row, double v_row, int c,
                        int c_end, bool zero_outside, float* o) {
  const int w = inter.width, h = inter.height;
  const sample_t<C> zero = {};
  for (; c < c_end; ++c, o += 4) {
    const double u = coord_at(ifi.a, c, u_row), v = coord_at(ifi.c, c, v_row);
    const double fu_floor = std::floor(u), fv_floor = std::floor(v);
    // Local pixel indices and weights.
    const int x0 = static_cast<int>(fu_floor) - inter.u0, y0 = static_cast<int>(fv_floor) - inter.v0;
    if (x0 < -1 || x0 >= w || y0 < -1 || y0 >= h) {
      if (zero_outside) std::memset(o, 0, 4 * sizeof(float));
      continue;
    }
    const float tx = static_cast<float>(u - fu_floor), ty = static_cast<float>(v - fv_floor);
    auto tap = [&](int x, int y) {
      return (x < 0 || x >= w || y < 0 || y >= h) ? zero : load_sample<C>(inter.row(y) + size_t(x) * C);
    };
    const sample_t<C> p00 = tap(x0, y0), p10 = tap(x0 + 1, y0), p01 = tap(x0, y0 + 1), p11 = tap(x0 + 1, y0 + 1);
    // (1 - ty) * ((1 - tx) * p00 + tx * p10) + ty * ((1 - tx) * p01 + tx * p11), each
    // sum a fused multiply-add of its first product.
    const sample_t<C> sx = zero + (1 - tx), sy = zero + (1 - ty);
    const sample_t<C> top = mul_add(sx, p00, tx * p10), bottom = mul_add(sx, p01, tx * p11);
    const v4 px = clamped_rgba<C>(mul_add(sy, top, ty * bottom));
    std::memcpy(o, &px, sizeof px);
  }
}

#if defined(__AVX2__) && defined(__FMA__)
constexpr bool kVectorWarp = true;
constexpr int kVectorChunk = 256;  // interior pixels whose taps are located before any is read

// Final pixels [c, c + n) of a row (n a multiple of 4, at most kVectorChunk) whose
// four taps all lie inside the intermediate window (no test), with AVX2, in two
// passes so that no load waits on the coordinate arithmetic: first every pixel's
// tap offset and weights (four doubles at a time, into small stack arrays), then
// the samples, two pixels per 256-bit register. Lane by lane the same operations
// and roundings as warp_pixels_scalar (IEEE operations round alike in vector and
// scalar form; min/max are written in the scalar comparisons' order).
template <int C>
void warp_interior(const IntermediateImage& inter, const Affine2& ifi, double u_row, double v_row, int c, int n,
                   float* o) {
  const int stride = inter.width * C;  // floats per intermediate row
  alignas(32) int32_t off[kVectorChunk];   // float offset of each pixel's top-left tap
  alignas(32) float wx[kVectorChunk], wy[kVectorChunk];  // its weights
  // The offset, (floor(v) - v0) * stride + (floor(u) - u0) * C, in double: integers
  // below 2^31 there, so every step is exact.
  const __m256d stride_d = _mm256_set1_pd(stride), c_d = _mm256_set1_pd(C);
  const __m256d origin = _mm256_set1_pd(double(inter.v0) * stride + double(inter.u0) * C);
  const __m256d du = _mm256_set1_pd(ifi.a), dv = _mm256_set1_pd(ifi.c);  // per column
  const __m256d ur = _mm256_set1_pd(u_row), vr = _mm256_set1_pd(v_row);
  for (int k = 0; k < n; k += 4) {
    const __m256d cc = _mm256_add_pd(_mm256_set1_pd(c + k), _mm256_setr_pd(0.5, 1.5, 2.5, 3.5));  // exact
    const __m256d u = _mm256_fmadd_pd(du, cc, ur), v = _mm256_fmadd_pd(dv, cc, vr);
    const __m256d fu = _mm256_floor_pd(u), fv = _mm256_floor_pd(v);
    const __m256d at = _mm256_fmadd_pd(fv, stride_d, _mm256_fmsub_pd(fu, c_d, origin));
    _mm_store_si128(reinterpret_cast<__m128i*>(off + k), _mm256_cvttpd_epi32(at));
    _mm_store_ps(wx + k, _mm256_cvtpd_ps(_mm256_sub_pd(u, fu)));
    _mm_store_ps(wy + k, _mm256_cvtpd_ps(_mm256_sub_pd(v, fv)));
  }
  const float* base = inter.pixels.data();
  const __m256 zero = _mm256_setzero_ps(), one = _mm256_set1_ps(1.0f);
  for (int j = 0; j < n; j += 2, o += 8) {
    // Weights: pixel j in the low four lanes, j + 1 in the high four.
    const __m256 tx = _mm256_blend_ps(_mm256_broadcast_ss(wx + j), _mm256_broadcast_ss(wx + j + 1), 0xf0);
    const __m256 ty = _mm256_blend_ps(_mm256_broadcast_ss(wy + j), _mm256_broadcast_ss(wy + j + 1), 0xf0);
    const __m256 sx = _mm256_sub_ps(one, tx), sy = _mm256_sub_ps(one, ty);
    const float* q0 = base + off[j];
    const float* q1 = base + off[j + 1];
    __m256 colour_in, alpha_in;  // per pixel: the colour to clamp, its alpha in every lane
    if constexpr (C == 4) {
      const __m256 p00 = _mm256_loadu2_m128(q1, q0), p10 = _mm256_loadu2_m128(q1 + 4, q0 + 4);
      const __m256 p01 = _mm256_loadu2_m128(q1 + stride, q0 + stride);
      const __m256 p11 = _mm256_loadu2_m128(q1 + stride + 4, q0 + stride + 4);
      const __m256 top = _mm256_fmadd_ps(sx, p00, _mm256_mul_ps(tx, p10));
      const __m256 bottom = _mm256_fmadd_ps(sx, p01, _mm256_mul_ps(tx, p11));
      colour_in = _mm256_fmadd_ps(sy, top, _mm256_mul_ps(ty, bottom));
      alpha_in = _mm256_permute_ps(colour_in, _MM_SHUFFLE(3, 3, 3, 3));
    } else {
      // Per pixel (L00, A00, L10, A10): the first pair is the sample, the second its right neighbour.
      const __m256 r0 = _mm256_loadu2_m128(q1, q0), r1 = _mm256_loadu2_m128(q1 + stride, q0 + stride);
      const __m256 r0x = _mm256_permute_ps(r0, _MM_SHUFFLE(3, 2, 3, 2));
      const __m256 r1x = _mm256_permute_ps(r1, _MM_SHUFFLE(3, 2, 3, 2));
      const __m256 top = _mm256_fmadd_ps(sx, r0, _mm256_mul_ps(tx, r0x));
      const __m256 bottom = _mm256_fmadd_ps(sx, r1, _mm256_mul_ps(tx, r1x));
      const __m256 la = _mm256_fmadd_ps(sy, top, _mm256_mul_ps(ty, bottom));  // (L, A) in lanes 0, 1
      colour_in = _mm256_add_ps(zero, _mm256_permute_ps(la, _MM_SHUFFLE(0, 0, 0, 0)));  // zero + L, as the scalar form
      alpha_in = _mm256_permute_ps(la, _MM_SHUFFLE(1, 1, 1, 1));
    }
    // max(0, min(hi, x)) is x < 0 ? 0 : (hi < x ? hi : x), NaN kept: vminps/vmaxps return
    // their second operand when the comparison is false.
    const __m256 a = _mm256_max_ps(zero, _mm256_min_ps(one, alpha_in));
    const __m256 colour = _mm256_max_ps(zero, _mm256_min_ps(_mm256_add_ps(zero, a), colour_in));
    _mm256_storeu_ps(o, _mm256_blend_ps(colour, a, 0x88));
  }
}
#else
constexpr bool kVectorWarp = false;
constexpr int kVectorChunk = 8;
template <int C>
void warp_interior(const IntermediateImage&, const Affine2&, double, double, int, int, float*) {}
#endif

template <int C, class Rows>
void warp_impl(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own, Rows&& dest,
               int row_begin, int row_end, int width, int height, const RowSpans* content = nullptr) {
  const Affine2 ifi = f.image_from_intermediate.inverse();  // intermediate_from_image
  const int w = inter.width, h = inter.height;
  const double u_lo = inter.u0, u_hi = inter.u0 + w, v_lo = inter.v0, v_hi = inter.v0 + h;
  // The rows that may hold non-zero pixels (all unless told): [y_first, y_last].
  int y_first = 0, y_last = h - 1;
  if (content) {
    while (y_first < h && content->lo[y_first] >= content->hi[y_first]) ++y_first;
    while (y_last >= y_first && content->lo[y_last] >= content->hi[y_last]) --y_last;
    if (y_first > y_last) {  // all zero
      if constexpr (fills_image<Rows>()) dest.zero_rows(0, height);
      return;
    }
  }
  const bool owns_all = own.begin == INT_MIN && own.end == INT_MAX;
  // Offsets of the vector kernel are int32.
  const bool vector = kVectorWarp && size_t(w) * size_t(h) * C < size_t(INT_MAX);
  row_end = std::min(row_end, height);
  for (int r = std::max(row_begin, 0); r < row_end; ++r) {
    // u(c) = a*(c+0.5) + [b*(r+0.5) + e], the bracket once per row: every
    // renderer and rank evaluates exactly this expression for pixel (c, r).
    const double u_row = coord_at(ifi.b, r, ifi.e), v_row = coord_at(ifi.d, r, ifi.f);
    int c0 = 0, c1 = width;
    column_range(ifi.a, ifi.a * 0.5 + u_row, u_lo, u_hi, width, &c0, &c1);
    column_range(ifi.c, ifi.c * 0.5 + v_row, v_lo, v_hi, width, &c0, &c1);
    if (content && c0 < c1) {
      // Only pixels with a tap in a row's written columns can be non-zero: the
      // rows the row's taps span (v between its first and last column), their
      // written columns' union, and the columns whose u can reach it.
      const double va = coord_at(ifi.c, c0, v_row), vb = coord_at(ifi.c, c1 - 1, v_row);
      const int ya = std::max(int(std::floor(std::min(va, vb))) - inter.v0 - 1, y_first);
      const int yb = std::min(int(std::floor(std::max(va, vb))) - inter.v0 + 2, y_last);
      int32_t xa = INT32_MAX, xb = INT32_MIN;
      for (int y = ya; y <= yb; ++y) xa = std::min(xa, content->lo[y]), xb = std::max(xb, content->hi[y]);
      xa = std::max(xa, 0), xb = std::min(xb, int32_t(w));
      if (xa >= xb) {
        if constexpr (fills_image<Rows>()) dest.zero_rows(r, r + 1);
        continue;
      }
      column_range(ifi.a, ifi.a * 0.5 + u_row, u_lo + xa, u_lo + xb, width, &c0, &c1);
      column_range(ifi.c, ifi.c * 0.5 + v_row, v_lo + ya, v_lo + yb + 1, width, &c0, &c1);
    }
    if (!owns_all) {
      const bool along_u = own.axis == 0;
      columns_with_floor_in(along_u ? ifi.a : ifi.c, along_u ? u_row : v_row, own.begin, own.end, &c0, &c1);
    }
    if (c0 >= c1) {
      if constexpr (fills_image<Rows>()) dest.zero_rows(r, r + 1);
      continue;
    }
    float* o = dest.row(r, c0, c1);
    // The interior: columns whose four taps all lie inside the window, floor(u) in
    // [u0, u0 + w - 1) and floor(v) in [v0, v0 + h - 1); the rest take the tap tests.
    int i0 = c0, i1 = c1;
    if (vector) {
      columns_with_floor_in(ifi.a, u_row, inter.u0, double(inter.u0) + w - 1, &i0, &i1);
      columns_with_floor_in(ifi.c, v_row, inter.v0, double(inter.v0) + h - 1, &i0, &i1);
      i1 = i0 + (i1 - i0) / 4 * 4;  // the vector kernel's step
    }
    if (i1 <= i0) i0 = i1 = c1;  // no vector span: all scalar
    warp_pixels_scalar<C>(inter, ifi, u_row, v_row, c0, i0, Rows::kWritesEverySpanPixel, o);
    for (int c = i0; c < i1; c += kVectorChunk)
      warp_interior<C>(inter, ifi, u_row, v_row, c, std::min(kVectorChunk, i1 - c), o + size_t(c - c0) * 4);
    warp_pixels_scalar<C>(inter, ifi, u_row, v_row, i1, c1, Rows::kWritesEverySpanPixel, o + size_t(i1 - c0) * 4);
    dest.done();
  }
}

}  // namespace

void warp_intermediate(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own,
                       Image& out, int row_begin, int row_end, const RowSpans* content) {
  if (inter.channels == 2)
    warp_impl<2>(inter, f, own, ImageRows{out}, row_begin, row_end, out.width, out.height, content);
  else
    warp_impl<4>(inter, f, own, ImageRows{out}, row_begin, row_end, out.width, out.height, content);
}

void warp_whole_image(const IntermediateImage& inter, const ViewFactorization& f, Image& out, const RowSpans* content) {
  if (inter.channels == 2)
    warp_impl<2>(inter, f, WarpOwnership{}, WholeImageRows{out}, 0, out.height, out.width, out.height, content);
  else
    warp_impl<4>(inter, f, WarpOwnership{}, WholeImageRows{out}, 0, out.height, out.width, out.height, content);
}

void warp_owned_spans(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own, int width,
                      int height, int row_begin, int row_end, std::vector<uint8_t>* out, const RowSpans* content) {
  if (inter.channels == 2)
    warp_impl<2>(inter, f, own, SpanRows{*out}, row_begin, row_end, width, height, content);
  else
    warp_impl<4>(inter, f, own, SpanRows{*out}, row_begin, row_end, width, height, content);
}

void warp_owned_rgba8_spans(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own,
                            int width, int height, int row_begin, int row_end, const Vec3* background,
                            std::vector<uint8_t>* out, const RowSpans* content) {
  thread_local std::vector<float> px;  // one row's float pixels (the pool's ranks warp on one thread each)
  if (inter.channels == 2)
    warp_impl<2>(inter, f, own, Rgba8SpanRows{{px}, *out, background}, row_begin, row_end, width, height, content);
  else
    warp_impl<4>(inter, f, own, Rgba8SpanRows{{px}, *out, background}, row_begin, row_end, width, height, content);
}

void warp_owned_rgba8(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own, int width,
                      int height, int row_begin, int row_end, const Vec3* background, uint8_t* frame,
                      const RowSpans* content) {
  thread_local std::vector<float> px;  // one row's float pixels
  if (inter.channels == 2)
    warp_impl<2>(inter, f, own, Rgba8FrameRows{{px}, frame, width, background}, row_begin, row_end, width, height,
                 content);
  else
    warp_impl<4>(inter, f, own, Rgba8FrameRows{{px}, frame, width, background}, row_begin, row_end, width, height,
                 content);
}

}  // namespace sw
