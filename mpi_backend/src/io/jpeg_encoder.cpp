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

}  // namespace sw
