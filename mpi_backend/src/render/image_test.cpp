// image_test.cpp: the 8-bit conversion rounds exactly as lround does, for every value class.
#include "render/image.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

namespace sw {
namespace {

uint8_t reference(float x) { return static_cast<uint8_t>(std::lround(std::clamp(x, 0.0f, 1.0f) * 255.0f)); }

TEST(Image, Rgba8RoundsHalfAwayFromZeroLikeLround) {
  // Values whose scaled form sits on and next to every .5 boundary, outside [0, 1], and random ones.
  std::vector<float> values = {0.0f, 1.0f, -0.5f, 1.5f, 1e-30f, 0.5f / 255.0f, 254.5f / 255.0f};
  for (int k = 0; k < 256; ++k) {
    const float y = (k + 0.5f) / 255.0f;
    values.insert(values.end(), {y, std::nextafter(y, 0.0f), std::nextafter(y, 1.0f)});
  }
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (int n = 0; n < 4000; ++n) values.push_back(u(rng));
  // Each value as alpha of a grey pixel of colour value * alpha, and as an opaque pixel's colour.
  Image img(static_cast<int>(values.size()), 2);
  for (size_t n = 0; n < values.size(); ++n) {
    float* a = img.pixel(static_cast<int>(n), 0);
    const float alpha = values[n], c = values[(n * 7919) % values.size()] * std::clamp(alpha, 0.0f, 1.0f);
    a[0] = a[1] = a[2] = c;
    a[3] = alpha;
    float* b = img.pixel(static_cast<int>(n), 1);
    b[0] = values[n];
    b[1] = 1 - values[n];
    b[2] = values[n] * 0.5f;
    b[3] = 1.0f;
  }
  const std::vector<uint8_t> got = to_rgba8(img);
  for (size_t p = 0; p < got.size() / 4; ++p) {
    const float* px = &img.rgba[4 * p];
    const float inv = px[3] > 0 ? 1.0f / px[3] : 0.0f;
    for (int c = 0; c < 3; ++c) ASSERT_EQ(got[4 * p + c], reference(px[c] * inv)) << "pixel " << p << " channel " << c;
    ASSERT_EQ(got[4 * p + 3], reference(px[3])) << "pixel " << p;
  }
}

}  // namespace
}  // namespace sw
