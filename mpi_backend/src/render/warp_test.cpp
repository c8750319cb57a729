// warp_test.cpp: the final warp against a plain per-pixel loop, bit for bit (the vector
// interior, the scalar ends, grey and colour), its span stream, and its strip tiling.
#include "render/warp.h"

#include <gtest/gtest.h>

#include <climits>
#include <cmath>
#include <cstring>
#include <random>
#include <utility>

namespace sw {
namespace {

// The formula of warp.h written as plainly as possible: every pixel, every tap tested.
// Fused multiply-adds where the build has FMA, as the warp's (coord_at, mul_add).
template <class T>
T fused(T a, T b, T c) {
#if defined(__FMA__)
  return std::fma(a, b, c);
#else
  return a * b + c;
#endif
}
float clamp_nan(float x, float lo, float hi) { return x < lo ? lo : (hi < x ? hi : x); }

// Writes the pixels whose sample point has a tap inside the window; returns them in `written`.
void reference_warp(const IntermediateImage& in, const Affine2& ifi, Image& out, std::vector<bool>* written) {
  const int C = in.channels;
  written->assign(size_t(out.width) * out.height, false);
  for (int r = 0; r < out.height; ++r) {
    const double u_row = fused(ifi.b, r + 0.5, ifi.e), v_row = fused(ifi.d, r + 0.5, ifi.f);
    for (int c = 0; c < out.width; ++c) {
      const double u = fused(ifi.a, c + 0.5, u_row), v = fused(ifi.c, c + 0.5, v_row);
      const int x0 = int(std::floor(u)) - in.u0, y0 = int(std::floor(v)) - in.v0;
      if (x0 < -1 || x0 >= in.width || y0 < -1 || y0 >= in.height) continue;
      const float tx = float(u - std::floor(u)), ty = float(v - std::floor(v));
      auto tap = [&](int x, int y, int ch) {
        return x < 0 || y < 0 || x >= in.width || y >= in.height ? 0.0f : in.row(y)[size_t(x) * C + ch];
      };
      float acc[4] = {};  // C of them written; the zeros keep GCC from warning
      for (int ch = 0; ch < C; ++ch) {
        const float top = fused(1 - tx, tap(x0, y0, ch), tx * tap(x0 + 1, y0, ch));
        const float bottom = fused(1 - tx, tap(x0, y0 + 1, ch), tx * tap(x0 + 1, y0 + 1, ch));
        acc[ch] = fused(1 - ty, top, ty * bottom);
      }
      const float a = clamp_nan(acc[C - 1], 0, 1);
      float* px = out.pixel(c, r);
      for (int ch = 0; ch < 3; ++ch) px[ch] = clamp_nan(C == 2 ? 0.0f + acc[0] : acc[ch], 0, 0.0f + a);  // grey: 0 + L
      px[3] = a;
      (*written)[size_t(r) * out.width + c] = true;
    }
  }
}

// A random intermediate window: premultiplied samples, some colour above alpha (specular),
// exact zeros and negative zeros among them.
IntermediateImage random_window(std::mt19937& rng, int channels) {
  std::uniform_int_distribution<int> size(1, 70), origin(-20, 40), kind(0, 9);
  std::uniform_real_distribution<float> unit(0, 1);
  IntermediateImage in;
  in.reset(origin(rng), origin(rng), size(rng), size(rng), channels);
  for (size_t p = 0; p < in.pixels.size(); p += channels) {
    const int k = kind(rng);
    const float a = k == 0 ? 0.0f : k == 1 ? 1.0f : unit(rng);
    for (int ch = 0; ch + 1 < channels; ++ch) in.pixels[p + ch] = k == 0 ? -0.0f : a * unit(rng) * (k == 2 ? 1.5f : 1);
    in.pixels[p + channels - 1] = k == 9 ? -0.0f : a;
  }
  return in;
}

// A random warp: rotation, scale, shear, and a translation that puts the window in view.
Affine2 random_image_from_intermediate(std::mt19937& rng, const IntermediateImage& in, int width, int height) {
  std::uniform_real_distribution<double> angle(-M_PI, M_PI), scale(0.4, 2.5), shear(-0.6, 0.6), jitter(-15, 15);
  const double t = angle(rng), s = scale(rng), h = shear(rng);
  Affine2 m;
  m.a = s * std::cos(t);
  m.b = -s * std::sin(t) + h;
  m.c = s * std::sin(t);
  m.d = s * std::cos(t);
  const double cu = in.u0 + in.width / 2.0, cv = in.v0 + in.height / 2.0;  // window centre to image centre
  m.e = width / 2.0 - (m.a * cu + m.b * cv) + jitter(rng);
  m.f = height / 2.0 - (m.c * cu + m.d * cv) + jitter(rng);
  return m;
}

// Every float's bits equal (a sentinel marks the pixels neither side wrote).
bool same_bits(const Image& a, const Image& b) {
  return a.width == b.width && a.height == b.height &&
         std::memcmp(a.rgba.data(), b.rgba.data(), a.rgba.size() * sizeof(float)) == 0;
}

Image sentinel_image(int w, int h) {
  Image img(w, h);
  const uint32_t bits = 0x7fc0dead;  // a NaN no pixel computes
  float f;
  std::memcpy(&f, &bits, sizeof f);
  std::fill(img.rgba.begin(), img.rgba.end(), f);
  return img;
}

TEST(Warp, EqualsThePerPixelFormulaBitForBit) {
  std::mt19937 rng(13);
  int trials = 0, interior_rows = 0;
  for (int channels : {2, 4})
    for (int n = 0; n < 150; ++n, ++trials) {
      const IntermediateImage in = random_window(rng, channels);
      const int width = 17 + n * 37 % 280, height = 9 + n % 53;  // wider than a band (128 columns) too
      ViewFactorization f;
      f.image_from_intermediate = random_image_from_intermediate(rng, in, width, height);
      Image want = sentinel_image(width, height), got = sentinel_image(width, height);
      std::vector<bool> written;
      reference_warp(in, f.image_from_intermediate.inverse(), want, &written);
      warp_intermediate(in, f, WarpOwnership{}, got);
      ASSERT_TRUE(same_bits(want, got)) << "channels " << channels << " trial " << n;
      for (int r = 0; r < height; ++r) {
        int run = 0;  // written pixels in a row: at least 8 in a row reach the vector kernel
        for (int c = 0; c < width; ++c) run += written[size_t(r) * width + c];
        interior_rows += run >= 16;
      }
    }
  EXPECT_GT(interior_rows, trials * 5);  // the vector interior ran, not only the scalar ends
}

// warp_whole_image sets every pixel (a sentinel-filled image comes out with none left) to
// warp_intermediate's bits over a zeroed image: whole window, random content spans (the
// window zeroed outside them, as the contract wants) and no content at all.
TEST(Warp, WholeImageWritesEveryPixelAsTheWarpOverZeros) {
  std::mt19937 rng(31);
  int zero_rows_seen = 0, partial_rows = 0;
  for (int channels : {2, 4})
    for (int n = 0; n < 90; ++n) {
      IntermediateImage in = random_window(rng, channels);
      const int width = 13 + n * 29 % 200, height = 7 + n % 41;
      ViewFactorization f;
      f.image_from_intermediate = random_image_from_intermediate(rng, in, width, height);
      RowSpans spans;
      const int mode = n % 3;  // 0: no content given, 1: random spans, 2: nothing written
      if (mode == 1) {
        std::uniform_int_distribution<int> col(-3, in.width + 3), keep(0, 3);
        spans.none(in.height);
        for (int y = 0; y < in.height; ++y) {
          if (keep(rng) == 0) continue;  // an empty row
          int a = col(rng), b = col(rng);
          if (a > b) std::swap(a, b);
          spans.lo[y] = a, spans.hi[y] = b;
        }
      } else if (mode == 2) {
        spans.none(in.height);
      }
      if (mode != 0)
        for (int y = 0; y < in.height; ++y)
          for (int x = 0; x < in.width; ++x)
            if (x < spans.lo[y] || x >= spans.hi[y])
              for (int ch = 0; ch < channels; ++ch) in.row(y)[size_t(x) * channels + ch] = 0.0f;
      const RowSpans* content = mode == 0 ? nullptr : &spans;
      Image want(width, height), got = sentinel_image(width, height);
      warp_intermediate(in, f, WarpOwnership{}, want, 0, INT_MAX, content);
      warp_whole_image(in, f, got, content);
      ASSERT_TRUE(same_bits(want, got)) << "channels " << channels << " trial " << n << " mode " << mode;
      for (int r = 0; r < height; ++r) {
        int nonzero = 0;
        for (int c = 0; c < width; ++c) nonzero += want.pixel(c, r)[3] != 0.0f;
        zero_rows_seen += nonzero == 0;
        partial_rows += nonzero > 0 && nonzero < width;
      }
    }
  EXPECT_GT(zero_rows_seen, 100);  // whole rows the warp zeroes
  EXPECT_GT(partial_rows, 100);    // rows zeroed at their ends only
}

TEST(Warp, SpansCarryTheImagePixelsAndNothingElse) {
  std::mt19937 rng(7);
  for (int channels : {2, 4})
    for (int n = 0; n < 60; ++n) {
      const IntermediateImage in = random_window(rng, channels);
      const int width = 40, height = 33;
      ViewFactorization f;
      f.image_from_intermediate = random_image_from_intermediate(rng, in, width, height);
      Image img(width, height);
      warp_intermediate(in, f, WarpOwnership{}, img);
      std::vector<uint8_t> spans;
      warp_owned_spans(in, f, WarpOwnership{}, width, height, 0, height, &spans);
      Image from_spans(width, height);
      size_t at = 0;
      int last_row = -1;
      while (at < spans.size()) {
        WarpSpan s;
        ASSERT_LE(at + sizeof s, spans.size());
        std::memcpy(&s, spans.data() + at, sizeof s);
        at += sizeof s;
        ASSERT_GT(s.row, last_row);  // one span per row, rows in order
        ASSERT_TRUE(s.c0 >= 0 && s.c0 < s.c1 && s.c1 <= width);
        last_row = s.row;
        const size_t bytes = size_t(s.c1 - s.c0) * 4 * sizeof(float);
        ASSERT_LE(at + bytes, spans.size());
        std::memcpy(from_spans.pixel(s.c0, s.row), spans.data() + at, bytes);
        at += bytes;
      }
      ASSERT_TRUE(same_bits(img, from_spans)) << "channels " << channels << " trial " << n;
    }
}

TEST(Warp, OwnedStripsTileTheImageWithNoPixelLostOrDoubled) {
  std::mt19937 rng(29);
  for (int axis : {0, 1})
    for (int n = 0; n < 40; ++n) {
      const IntermediateImage in = random_window(rng, n % 2 ? 4 : 2);
      const int width = 48, height = 40;
      ViewFactorization f;
      f.image_from_intermediate = random_image_from_intermediate(rng, in, width, height);
      Image whole = sentinel_image(width, height);
      warp_intermediate(in, f, WarpOwnership{}, whole);
      // Cuts through the window's columns (rows), first and last strips open-ended.
      const int lo = axis == 0 ? in.u0 : in.v0, extent = axis == 0 ? in.width : in.height;
      std::vector<int> cuts{INT_MIN};
      for (int k = 1; k < 4; ++k) cuts.push_back(lo + extent * k / 4 + int(rng() % 3) - 1);
      std::sort(cuts.begin() + 1, cuts.end());
      cuts.push_back(INT_MAX);
      std::vector<int> writers(size_t(width) * height, 0);
      Image tiled = sentinel_image(width, height);
      for (size_t s = 0; s + 1 < cuts.size(); ++s) {
        Image strip = sentinel_image(width, height);
        warp_intermediate(in, f, WarpOwnership{axis, cuts[s], cuts[s + 1]}, strip);
        const Image blank = sentinel_image(width, height);
        for (size_t p = 0; p < writers.size(); ++p)
          if (std::memcmp(&strip.rgba[4 * p], &blank.rgba[4 * p], 4 * sizeof(float)) != 0) {
            ++writers[p];
            std::memcpy(&tiled.rgba[4 * p], &strip.rgba[4 * p], 4 * sizeof(float));
          }
      }
      for (int w : writers) ASSERT_LE(w, 1) << "axis " << axis << " trial " << n;
      ASSERT_TRUE(same_bits(whole, tiled)) << "axis " << axis << " trial " << n;
    }
}

// The 8-bit spans are the float spans converted span by span (rgba8_from_pixels), byte for
// byte, with and without a background, for whole images and owned strips, grey and colour.
TEST(Warp, Rgba8SpansAreTheFloatSpansConverted) {
  std::mt19937 rng(41);
  const Vec3 background{0.25, 0.5, 0.75};
  int spans_seen = 0;
  for (int channels : {2, 4})
    for (int n = 0; n < 60; ++n) {
      const IntermediateImage in = random_window(rng, channels);
      const int width = 40 + n % 7 * 40, height = 33;  // past a 64-pixel background chunk too
      ViewFactorization f;
      f.image_from_intermediate = random_image_from_intermediate(rng, in, width, height);
      const int axis = n % 2, lo = axis == 0 ? in.u0 : in.v0, extent = axis == 0 ? in.width : in.height;
      const WarpOwnership own = n % 3 == 0 ? WarpOwnership{} : WarpOwnership{axis, lo + extent / 3, lo + extent};
      for (const Vec3* bg : {static_cast<const Vec3*>(nullptr), &background}) {
        std::vector<uint8_t> floats, want, got = {1, 2, 3};  // appended to: what was there stays
        warp_owned_spans(in, f, own, width, height, 2, height - 1, &floats);
        want = got;
        for (size_t at = 0; at < floats.size();) {
          WarpSpan s;
          std::memcpy(&s, floats.data() + at, sizeof s);
          at += sizeof s;
          const size_t px = size_t(s.c1 - s.c0), o = want.size();
          want.resize(o + sizeof s + 4 * px);
          std::memcpy(want.data() + o, &s, sizeof s);
          rgba8_from_pixels(reinterpret_cast<const float*>(floats.data() + at), px, bg, want.data() + o + sizeof s);
          at += px * 4 * sizeof(float);
          ++spans_seen;
        }
        warp_owned_rgba8_spans(in, f, own, width, height, 2, height - 1, bg, &got);
        ASSERT_EQ(want, got) << "channels " << channels << " trial " << n << (bg ? " background" : "");
      }
    }
  EXPECT_GT(spans_seen, 1000);  // not vacuous: the streams held spans
}

// Warped straight into an 8-bit frame holding the background's value, the pixels are those
// the 8-bit spans copied into that frame give, byte for byte (zeros and -0 included).
TEST(Warp, Rgba8FrameEqualsItsSpansCopiedIn) {
  std::mt19937 rng(43);
  const Vec3 background{0.125, 0.5, 1.0};
  int pixels_written = 0;
  for (int channels : {2, 4})
    for (int n = 0; n < 60; ++n) {
      const IntermediateImage in = random_window(rng, channels);
      const int width = 40 + n % 5 * 50, height = 31;
      ViewFactorization f;
      f.image_from_intermediate = random_image_from_intermediate(rng, in, width, height);
      const int axis = n % 2, lo = axis == 0 ? in.u0 : in.v0, extent = axis == 0 ? in.width : in.height;
      const WarpOwnership own = n % 3 == 0 ? WarpOwnership{} : WarpOwnership{axis, lo, lo + extent / 2};
      for (const Vec3* bg : {static_cast<const Vec3*>(nullptr), &background}) {
        uint8_t fill[4];
        const float zero[4] = {0, 0, 0, 0};
        rgba8_from_pixels(zero, 1, bg, fill);
        std::vector<uint8_t> want(size_t(width) * height * 4), got;
        for (size_t p = 0; p < want.size(); p += 4) std::memcpy(&want[p], fill, 4);
        got = want;
        std::vector<uint8_t> spans;
        warp_owned_rgba8_spans(in, f, own, width, height, 1, height, bg, &spans);
        for (size_t at = 0; at < spans.size();) {
          WarpSpan s;
          std::memcpy(&s, spans.data() + at, sizeof s);
          at += sizeof s;
          std::memcpy(&want[(size_t(s.row) * width + s.c0) * 4], spans.data() + at, size_t(s.c1 - s.c0) * 4);
          at += size_t(s.c1 - s.c0) * 4;
          pixels_written += s.c1 - s.c0;
        }
        warp_owned_rgba8(in, f, own, width, height, 1, height, bg, got.data());
        ASSERT_EQ(want, got) << "channels " << channels << " trial " << n << (bg ? " background" : "");
      }
    }
  EXPECT_GT(pixels_written, 10000);  // not vacuous: the warps wrote pixels
}

}  // namespace
}  // namespace sw
