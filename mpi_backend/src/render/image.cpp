// image.cpp: background compositing and 8-bit conversion of final images.
#include "render/image.h"

#include <algorithm>
#include <cmath>
#include <cstring>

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

// Four pixels (16 floats) at a time with GCC vector extensions: the same
// operations as the scalar form below, lane by lane (IEEE division and
// multiplication round identically in vector and scalar form), so the bytes
// do not depend on where a pixel falls. It runs on every frame at rank 0.
static void rgba8_core(const float* px, size_t n, uint8_t* out) {
  typedef float v16f __attribute__((vector_size(64)));
  typedef int32_t v16i __attribute__((vector_size(64)));
  typedef uint8_t v16b __attribute__((vector_size(16)));
  size_t p = 0;
  const v16i alpha_lane = {0, 0, 0, -1, 0, 0, 0, -1, 0, 0, 0, -1, 0, 0, 0, -1};
  for (; p + 4 <= n; p += 4) {
    v16f v;
    std::memcpy(&v, px + 4 * p, sizeof v);
    const v16f a = __builtin_shufflevector(v, v, 3, 3, 3, 3, 7, 7, 7, 7, 11, 11, 11, 11, 15, 15, 15, 15);
    const v16f zero = {}, one = zero + 1.0f;
    const v16f inv = a > zero ? one / a : zero;
    const v16f factor = alpha_lane ? one : inv;       // alpha keeps its value; colour is divided by alpha
    v16f s = v * factor;
    s = s < zero ? zero : s;
    s = s > one ? one : s;                            // clamp to [0, 1]
    const v16f y = s * 255.0f;
    const v16i t = __builtin_convertvector(y, v16i);  // trunc
    const v16f frac = y - __builtin_convertvector(t, v16f);
    const v16i q = t + (frac >= 0.5f ? 1 : 0);        // round half away from zero (y >= 0)
    const v16b b = __builtin_convertvector(q, v16b);
    std::memcpy(out + 4 * p, &b, sizeof b);
  }
  for (; p < n; ++p) {
    const float a = std::clamp(px[4 * p + 3], 0.0f, 1.0f);
    const float inv = px[4 * p + 3] > 0 ? 1.0f / px[4 * p + 3] : 0.0f;  // straight alpha = premultiplied / alpha
    for (int c = 0; c < 3; ++c) out[4 * p + c] = quantize(std::clamp(px[4 * p + c] * inv, 0.0f, 1.0f) * 255.0f);
    out[4 * p + 3] = quantize(a * 255.0f);
  }
}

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

}  // namespace sw
