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

template <int C>
void warp_impl(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own, Image& out,
               int row_begin, int row_end) {
  const Affine2 ifi = f.image_from_intermediate.inverse();  // intermediate_from_image
  const int w = inter.width, h = inter.height;
  const double u_lo = inter.u0, u_hi = inter.u0 + w, v_lo = inter.v0, v_hi = inter.v0 + h;
  const bool owns_all = own.begin == INT_MIN && own.end == INT_MAX;
  const sample_t<C> zero = {};
  row_end = std::min(row_end, out.height);
  for (int r = std::max(row_begin, 0); r < row_end; ++r) {
    // u(c) = a*(c+0.5) + [b*(r+0.5) + e], the bracket once per row: every
    // renderer and rank evaluates exactly this expression for pixel (c, r).
    const double u_row = ifi.b * (r + 0.5) + ifi.e, v_row = ifi.d * (r + 0.5) + ifi.f;
    int c0 = 0, c1 = out.width;
    column_range(ifi.a, ifi.a * 0.5 + u_row, u_lo, u_hi, out.width, &c0, &c1);
    column_range(ifi.c, ifi.c * 0.5 + v_row, v_lo, v_hi, out.width, &c0, &c1);
    for (int c = c0; c < c1; ++c) {
      const double u = ifi.a * (c + 0.5) + u_row, v = ifi.c * (c + 0.5) + v_row;
      const double fu_floor = std::floor(u), fv_floor = std::floor(v);
      if (!owns_all) {
        const double owned_at = own.axis == 0 ? fu_floor : fv_floor;
        if (owned_at < own.begin || owned_at >= own.end) continue;
      }
      // Local pixel indices and weights.
      const int x0 = static_cast<int>(fu_floor) - inter.u0, y0 = static_cast<int>(fv_floor) - inter.v0;
      if (x0 < -1 || x0 >= w || y0 < -1 || y0 >= h) continue;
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
      float* o = out.pixel(c, r);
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
  }
}

}  // namespace

void warp_intermediate(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own,
                       Image& out, int row_begin, int row_end) {
  if (inter.channels == 2)
    warp_impl<2>(inter, f, own, out, row_begin, row_end);
  else
    warp_impl<4>(inter, f, own, out, row_begin, row_end);
}

}  // namespace sw
