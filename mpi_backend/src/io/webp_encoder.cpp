// webp_encoder.cpp: WebP (lossy VP8 with lossless alpha, or lossless VP8L) through libwebp's advanced API.
#include <webp/encode.h>

#include <stdexcept>
#include <string>

#include "io/image_encoders.h"

namespace sw {

std::vector<unsigned char> webp_encode(const uint8_t* rgba, int width, int height, const WebpOptions& o) {
  WebPConfig config;
  if (!WebPConfigInit(&config)) throw std::runtime_error("libwebp version mismatch");
  if (o.lossless) {
    config.lossless = 1;
    config.exact = 1;  // keep the colour of fully transparent pixels (decode == input)
  }
  config.quality = o.quality;
  config.method = o.method;
  config.thread_level = 0;  // one core: rank 0 encodes while the others render
  if (!WebPValidateConfig(&config)) throw std::invalid_argument("WebP options out of range");

  WebPPicture pic;
  if (!WebPPictureInit(&pic)) throw std::runtime_error("libwebp version mismatch");
  pic.width = width;
  pic.height = height;
  pic.use_argb = o.lossless;  // lossless works on ARGB; lossy converts to YUVA once
  WebPMemoryWriter writer;
  WebPMemoryWriterInit(&writer);
  pic.writer = WebPMemoryWrite;
  pic.custom_ptr = &writer;
  const bool ok = WebPPictureImportRGBA(&pic, rgba, width * 4) && WebPEncode(&config, &pic);
  const int error = pic.error_code;
  WebPPictureFree(&pic);
  if (!ok) {
    WebPMemoryWriterClear(&writer);
    throw std::runtime_error("WebP encoding failed (libwebp error " + std::to_string(error) + ")");
  }
  std::vector<unsigned char> out(writer.mem, writer.mem + writer.size);
  WebPMemoryWriterClear(&writer);
  return out;
}

}  // namespace sw
