// image_io.cpp: OpenImageIO encoders (to memory, and to files through the same path).
#include "render/image_io.h"

#include <OpenImageIO/filesystem.h>
#include <OpenImageIO/imageio.h>

#include <algorithm>
#include <cctype>
#include <fstream>
#include <stdexcept>

namespace sw {

ImageFormat format_from_path(const std::string& path) {
  auto dot = path.find_last_of('.');
  std::string ext = dot == std::string::npos ? "" : path.substr(dot + 1);
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  if (ext == "png") return ImageFormat::png;
  if (ext == "jpg" || ext == "jpeg") return ImageFormat::jpeg;
  if (ext == "tif" || ext == "tiff") return ImageFormat::tiff_float;
  if (ext == "rgba") return ImageFormat::raw_rgba8;
  throw std::invalid_argument("output file extension '." + ext + "' is not one of .png, .jpg, .jpeg, .tif, .tiff, .rgba");
}

const char* mime_type(ImageFormat f) {
  switch (f) {
    case ImageFormat::png: return "image/png";
    case ImageFormat::jpeg: return "image/jpeg";
    case ImageFormat::tiff_float: return "image/tiff";
    case ImageFormat::raw_rgba8: return "application/octet-stream";
    case ImageFormat::raw_float: return "application/octet-stream";
  }
  return "application/octet-stream";
}

std::vector<unsigned char> encode_image(const Image& img, ImageFormat format, int jpeg_quality) {
  if (format == ImageFormat::raw_rgba8) {
    std::vector<unsigned char> out(img.rgba.size());
    to_rgba8(img, out.data());
    return out;
  }
  if (format == ImageFormat::raw_float) {
    std::vector<unsigned char> out(img.rgba.size() * sizeof(float));
    float* f = reinterpret_cast<float*>(out.data());
    for (size_t p = 0; p < img.rgba.size(); p += 4) {
      float a = img.rgba[p + 3], inv = a > 0 ? 1.0f / a : 0.0f;
      for (int c = 0; c < 3; ++c) f[p + c] = img.rgba[p + c] * inv;
      f[p + 3] = a;
    }
    return out;
  }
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
    // zlib level 6 (libpng's default) took ~100 ms for 512x512; level 2 is
    // several times faster for a few percent more bytes, right for frames.
    spec.attribute("png:compressionLevel", 2);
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

void write_image(const Image& img, const std::string& path, int jpeg_quality) {
  std::vector<unsigned char> bytes = encode_image(img, format_from_path(path), jpeg_quality);
  std::ofstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error("cannot open '" + path + "' for writing");
  f.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  if (!f) throw std::runtime_error("writing '" + path + "' failed");
}

}  // namespace sw
