// image.cpp: background compositing and 8-bit conversion of final images.
#include "render/image.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#if defined(__AVX2__)
#include <immintrin.h>
#endif

namespace sw {

// px <- px + (1 - alpha) * background, alpha <- 1, for n pixels. std::fma pins the
// rounding (one rounding, whatever the compiler would contract), so every caller
// (the whole image, a rank's pixels) gets the same bits.
static void over_background_pixels(float* px, size_t n, const float b[3]) {
  for (size_t p = 0; p < n; ++p, px += 4) {
    const float t = 1.0f - px[3];  // what shows through
    for (int c = 0; c < 3; ++c) px[c] = std::min(1.0f, std::fma(t, b[c], px[c]));
    px[3] = 1.0f;
  }
}

void composite_over_background(Image& img, Vec3 bg) {
  const float b[3] = {static_cast<float>(bg.x), static_cast<float>(bg.y), static_cast<float>(bg.z)};
  over_background_pixels(img.rgba.data(), img.rgba.size() / 4, b);
}

namespace {

// lround(clamp(x, 0, 1) * 255) for x already clamped and scaled, y = x * 255 in
// [0, 255]: round half away from zero is trunc(y) + (frac >= 0.5), exact in
// float (y < 2^24), and unlike lround it vectorizes.
inline uint8_t quantize(float y) {
  const float t = static_cast<float>(static_cast<int>(y));
  return static_cast<uint8_t>(static_cast<int>(t) + (y - t >= 0.5f ? 1 : 0));
}

}  // namespace

// Eight floats at a time (one AVX2 register, two SSE ones) with GCC vector
// extensions: the same operations as the scalar tails, lane by lane (IEEE
// division and multiplication round identically in vector and scalar form),
// so the bytes do not depend on where a pixel falls. It runs on every frame.
// The width is the machine's, not wider: a 16-float vector on an AVX2 host
// was split into scalar compares and byte inserts by GCC 12 (2.8 ms per
// 512x512 frame against 0.35 ms in this form, same bytes).
typedef float v8f __attribute__((vector_size(32)));
typedef int32_t v8i __attribute__((vector_size(32)));

// quantize() on 8 lanes of s, already clamped to [0, 1].
static inline v8i quantize8(v8f s) {
  const v8f y = s * 255.0f;
  const v8i t = __builtin_convertvector(y, v8i);  // trunc
  return t + (y - __builtin_convertvector(t, v8f) >= 0.5f ? 1 : 0);
}

// 32 values in [0, 255] as 32 bytes, in order.
static inline void store_bytes32(const v8i q[4], uint8_t* out) {
#if defined(__AVX2__)
  // The packs work within 128-bit lanes; the permute puts the four quarters back in order.
  const __m256i ab = _mm256_packs_epi32(reinterpret_cast<__m256i>(q[0]), reinterpret_cast<__m256i>(q[1]));
  const __m256i cd = _mm256_packs_epi32(reinterpret_cast<__m256i>(q[2]), reinterpret_cast<__m256i>(q[3]));
  const __m256i r = _mm256_permutevar8x32_epi32(_mm256_packus_epi16(ab, cd), _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(out), r);
#else
  for (int k = 0; k < 4; ++k)
    for (int i = 0; i < 8; ++i) out[8 * k + i] = static_cast<uint8_t>(q[k][i]);
#endif
}

// Straight alpha = premultiplied / alpha (kUnpremultiply), or every float as is (JPEG's
// colour over black), clamped to [0, 1] and quantized; n floats, a multiple of 4.
template <bool kUnpremultiply>
static void quantize_floats(const float* x, size_t n, uint8_t* out) {
  const v8f zero = {}, one = zero + 1.0f;
  const v8i alpha_lane = {0, 0, 0, -1, 0, 0, 0, -1};
  size_t i = 0;
  for (; i + 32 <= n; i += 32) {
    v8i q[4];
    for (int k = 0; k < 4; ++k) {
      v8f s;
      std::memcpy(&s, x + i + 8 * k, sizeof s);
      if constexpr (kUnpremultiply) {
        const v8f a = __builtin_shufflevector(s, s, 3, 3, 3, 3, 7, 7, 7, 7);
        const v8f inv = a > zero ? one / a : zero;
        s = s * (alpha_lane ? one : inv);  // alpha keeps its value; colour is divided by alpha
      }
      s = s < zero ? zero : s;
      s = s > one ? one : s;
      q[k] = quantize8(s);
    }
    store_bytes32(q, out + i);
  }
  for (; i < n; i += 4) {
    const float a = x[i + 3];
    const float inv = kUnpremultiply ? (a > 0 ? 1.0f / a : 0.0f) : 1.0f;
    for (int c = 0; c < 3; ++c) out[i + c] = quantize(std::clamp(x[i + c] * inv, 0.0f, 1.0f) * 255.0f);
    out[i + 3] = quantize(std::clamp(a, 0.0f, 1.0f) * 255.0f);
  }
}

static void rgba8_core(const float* px, size_t n, uint8_t* out) { quantize_floats<true>(px, 4 * n, out); }

void to_rgba8(const Image& img, uint8_t* out) { rgba8_core(img.rgba.data(), img.rgba.size() / 4, out); }

void rgba8_from_pixels(const float* px, size_t n, const Vec3* background, uint8_t* out) {
  if (!background) {
    rgba8_core(px, n, out);
    return;
  }
  const float b[3] = {static_cast<float>(background->x), static_cast<float>(background->y),
                      static_cast<float>(background->z)};
  constexpr size_t kChunk = 64;  // pixels composited over the background on the stack, then converted
  float tmp[4 * kChunk];
  for (size_t at = 0; at < n; at += kChunk) {
    const size_t m = std::min(kChunk, n - at);
    std::memcpy(tmp, px + 4 * at, m * 4 * sizeof(float));
    over_background_pixels(tmp, m, b);
    rgba8_core(tmp, m, out + 4 * at);
  }
}

std::vector<uint8_t> to_rgba8(const Image& img) {
  std::vector<uint8_t> out(img.rgba.size());
  to_rgba8(img, out.data());
  return out;
}

void quantize_over_black(const Image& img, uint8_t* out) {
  quantize_floats<false>(img.rgba.data(), img.rgba.size(), out);
}

}  // namespace sw
