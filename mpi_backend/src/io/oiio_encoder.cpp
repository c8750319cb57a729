// oiio_encoder.cpp: the OpenImageIO encoders (TIFF float, and the previous PNG / JPEG path kept as the
// benchmark's baseline), from the float image, conversion included.
#include <OpenImageIO/filesystem.h>
#include <OpenImageIO/imageio.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "io/image_encoders.h"

namespace sw {

std::vector<unsigned char> encode_image_oiio(const Image& img, ImageFormat format, int jpeg_quality, int png_level) {
  if (format != ImageFormat::png && format != ImageFormat::jpeg && format != ImageFormat::tiff_float)
    throw std::invalid_argument("OpenImageIO encodes png, jpeg and tiff only");
  std::vector<unsigned char> bytes;
  OIIO::Filesystem::IOVecOutput sink(bytes);  // encode into memory
  const char* ext = format == ImageFormat::png ? "out.png" : format == ImageFormat::jpeg ? "out.jpg" : "out.tif";
  auto out = OIIO::ImageOutput::create(ext);
  if (!out) throw std::runtime_error(std::string("OpenImageIO cannot create ") + ext + ": " + OIIO::geterror());
  out->set_ioproxy(&sink);
  std::vector<uint8_t> rgba8;
  std::vector<float> straight;
  bool ok = false;
  if (format == ImageFormat::tiff_float) {
    // Straight (unassociated) float RGBA.
    straight.resize(img.rgba.size());
    for (size_t p = 0; p < img.rgba.size(); p += 4) {
      float a = img.rgba[p + 3], inv = a > 0 ? 1.0f / a : 0.0f;
      for (int c = 0; c < 3; ++c) straight[p + c] = img.rgba[p + c] * inv;
      straight[p + 3] = a;
    }
    OIIO::ImageSpec spec(img.width, img.height, 4, OIIO::TypeDesc::FLOAT);
    spec.attribute("oiio:UnassociatedAlpha", 1);
    ok = out->open(ext, spec) && out->write_image(OIIO::TypeDesc::FLOAT, straight.data());
  } else if (format == ImageFormat::png) {
    rgba8 = to_rgba8(img);
    OIIO::ImageSpec spec(img.width, img.height, 4, OIIO::TypeDesc::UINT8);
    spec.attribute("oiio:UnassociatedAlpha", 1);  // our bytes are straight alpha already
    // zlib level 6 (libpng's default) took ~100 ms for 512x512; level 2 was the service's choice
    // before the libdeflate writer (png_encoder.cpp).
    spec.attribute("png:compressionLevel", png_level);
    ok = out->open(ext, spec) && out->write_image(OIIO::TypeDesc::UINT8, rgba8.data());
  } else {
    // JPEG has no alpha: the colour is composited over black (premultiplied colour as is).
    rgba8.resize(size_t(img.width) * img.height * 3);
    for (size_t p = 0, q = 0; p < img.rgba.size(); p += 4, q += 3)
      for (int c = 0; c < 3; ++c)
        rgba8[q + c] = static_cast<uint8_t>(std::lround(std::clamp(img.rgba[p + c], 0.0f, 1.0f) * 255.0f));
    OIIO::ImageSpec spec(img.width, img.height, 3, OIIO::TypeDesc::UINT8);
    spec.attribute("CompressionQuality", std::clamp(jpeg_quality, 1, 100));
    ok = out->open(ext, spec) && out->write_image(OIIO::TypeDesc::UINT8, rgba8.data());
  }
  if (!ok) throw std::runtime_error("image encoding failed: " + out->geterror());
  out->close();
  return bytes;
}

}  // namespace sw
