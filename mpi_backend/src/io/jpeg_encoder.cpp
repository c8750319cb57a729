// jpeg_encoder.cpp: JPEG through libjpeg-turbo's TurboJPEG API, straight from RGBX rows.
#include <turbojpeg.h>

#include <algorithm>
#include <cstring>
#include <memory>
#include <stdexcept>
#include <string>

#include "io/image_encoders.h"

namespace sw {

namespace {

// One compressor handle per thread (tjInitCompress allocates the libjpeg state).
tjhandle compressor() {
  struct Free {
    void operator()(void* h) const { tjDestroy(h); }
  };
  thread_local std::unique_ptr<void, Free> handle(tjInitCompress());
  if (!handle) throw std::runtime_error(std::string("tjInitCompress failed: ") + tjGetErrorStr());
  return handle.get();
}

}  // namespace

std::vector<unsigned char> jpeg_encode_turbo(const uint8_t* rgbx, int width, int height, int quality) {
  tjhandle h = compressor();
  // Compress into a buffer of the worst-case size we own (no realloc inside libjpeg), then copy
  // out only the bytes written.
  const unsigned long bound = tjBufSize(width, height, TJSAMP_420);
  thread_local std::vector<unsigned char> buf;
  if (buf.size() < bound) buf.resize(bound);
  unsigned char* out = buf.data();
  unsigned long size = bound;
  if (tjCompress2(h, rgbx, width, width * 4, height, TJPF_RGBX, &out, &size, TJSAMP_420, std::clamp(quality, 1, 100),
                  TJFLAG_NOREALLOC) != 0)
    throw std::runtime_error(std::string("JPEG encoding failed: ") + tjGetErrorStr2(h));
  return std::vector<unsigned char>(out, out + size);
}

// Premultiplied colour over black, quantized as to_rgba8 quantizes (lround of clamp(x, 0, 1) * 255:
// trunc(y) + (frac >= 0.5)); every float is treated the same, 16 at a time with GCC vector
// extensions (the scalar tail does the same operations), and the X byte, the rounded alpha, is
// ignored by TJPF_RGBX.
void to_rgbx8_over_black(const Image& img, uint8_t* out) {
  typedef float v16f __attribute__((vector_size(64)));
  typedef int32_t v16i __attribute__((vector_size(64)));
  typedef uint8_t v16b __attribute__((vector_size(16)));
  const float* x = img.rgba.data();
  const size_t n = img.rgba.size();
  size_t i = 0;
  for (; i + 16 <= n; i += 16) {
    v16f v;
    std::memcpy(&v, x + i, sizeof v);
    const v16f zero = {}, one = zero + 1.0f;
    v = v < zero ? zero : v;
    v = v > one ? one : v;
    const v16f y = v * 255.0f;
    const v16i t = __builtin_convertvector(y, v16i);
    const v16i q = t + (y - __builtin_convertvector(t, v16f) >= 0.5f ? 1 : 0);
    const v16b b = __builtin_convertvector(q, v16b);
    std::memcpy(out + i, &b, sizeof b);
  }
  for (; i < n; ++i) {
    const float y = std::min(std::max(x[i], 0.0f), 1.0f) * 255.0f;
    const int t = static_cast<int>(y);
    out[i] = static_cast<uint8_t>(t + (y - static_cast<float>(t) >= 0.5f ? 1 : 0));
  }
}

}  // namespace sw
