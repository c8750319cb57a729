// image.cpp: background compositing and 8-bit conversion of final images.
#include "render/image.h"

#include <algorithm>
#include <cmath>

namespace sw {

void composite_over_background(Image& img, Vec3 bg) {
  const float b[3] = {static_cast<float>(bg.x), static_cast<float>(bg.y), static_cast<float>(bg.z)};
  for (size_t p = 0; p < img.rgba.size(); p += 4) {
    float* px = &img.rgba[p];
    const float t = 1.0f - px[3];  // what shows through
    for (int c = 0; c < 3; ++c) px[c] = std::min(1.0f, px[c] + t * b[c]);
    px[3] = 1.0f;
  }
}

std::vector<uint8_t> to_rgba8(const Image& img) {
  std::vector<uint8_t> out(img.rgba.size());
  auto q = [](float x) { return static_cast<uint8_t>(std::lround(std::clamp(x, 0.0f, 1.0f) * 255.0f)); };
  for (size_t p = 0; p < img.rgba.size(); p += 4) {
    const float a = img.rgba[p + 3];
    const float inv = a > 0 ? 1.0f / a : 0.0f;  // straight alpha = premultiplied / alpha
    for (int c = 0; c < 3; ++c) out[p + c] = q(img.rgba[p + c] * inv);
    out[p + 3] = q(a);
  }
  return out;
}

}  // namespace sw
