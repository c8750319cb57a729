// image_io.cpp: the one encode entry point (per wire format, the encoder chosen in
// results/bench/encode.md) and file writing through it.
#include "io/image_io.h"

#include <algorithm>
#include <cctype>
#include <fstream>
#include <stdexcept>

#include "io/image_encoders.h"
#include "render/frame_buffers.h"

namespace sw {

// Encoder Defaults (results/bench/encode.md has the figures behind them)
constexpr PngOptions kPng{1, PngFilter::paeth, PngDeflate::runs};  // level (unused by runs), row filter, coder
constexpr int kWebpMethod = 0;                // libwebp effort, 0 = fastest

ImageFormat format_from_path(const std::string& path) {
  auto dot = path.find_last_of('.');
  std::string ext = dot == std::string::npos ? "" : path.substr(dot + 1);
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  if (ext == "png") return ImageFormat::png;
  if (ext == "jpg" || ext == "jpeg") return ImageFormat::jpeg;
  if (ext == "webp") return ImageFormat::webp;
  if (ext == "tif" || ext == "tiff") return ImageFormat::tiff_float;
  if (ext == "rgba") return ImageFormat::raw_rgba8;
  throw std::invalid_argument("output file extension '." + ext +
                              "' is not one of .png, .jpg, .jpeg, .webp, .tif, .tiff, .rgba");
}

const char* mime_type(ImageFormat f) {
  switch (f) {
    case ImageFormat::png: return "image/png";
    case ImageFormat::jpeg: return "image/jpeg";
    case ImageFormat::webp: return "image/webp";
    case ImageFormat::tiff_float: return "image/tiff";
    case ImageFormat::raw_rgba8: return "application/octet-stream";
    case ImageFormat::raw_float: return "application/octet-stream";
  }
  return "application/octet-stream";
}

bool encodes_from_rgba8(ImageFormat f) {
  return f == ImageFormat::raw_rgba8 || f == ImageFormat::png || f == ImageFormat::webp;
}

std::vector<unsigned char> encode_rgba8(std::vector<uint8_t>&& rgba, int width, int height, ImageFormat format,
                                        int jpeg_quality) {
  if (rgba.size() != size_t(width) * height * 4) throw std::invalid_argument("encode_rgba8: size mismatch");
  switch (format) {
    case ImageFormat::raw_rgba8: return std::move(rgba);
    case ImageFormat::png: return png_encode_deflate(rgba.data(), width, height, kPng);
    case ImageFormat::webp: {
      WebpOptions o;
      o.quality = static_cast<float>(std::clamp(jpeg_quality, 1, 100));
      o.method = kWebpMethod;
      return webp_encode(rgba.data(), width, height, o);
    }
    default: throw std::invalid_argument("encode_rgba8: the format does not start from RGBA8");
  }
}

std::vector<unsigned char> encode_image(const Image& img, ImageFormat format, int jpeg_quality) {
  switch (format) {
    case ImageFormat::raw_rgba8: {
      std::vector<unsigned char> out = take_frame_buffer(img.rgba.size());  // every byte written below
      to_rgba8(img, out.data());
      return out;
    }
    case ImageFormat::raw_float: {
      std::vector<unsigned char> out(img.rgba.size() * sizeof(float));
      float* f = reinterpret_cast<float*>(out.data());
      for (size_t p = 0; p < img.rgba.size(); p += 4) {
        float a = img.rgba[p + 3], inv = a > 0 ? 1.0f / a : 0.0f;
        for (int c = 0; c < 3; ++c) f[p + c] = img.rgba[p + c] * inv;
        f[p + 3] = a;
      }
      return out;
    }
    case ImageFormat::tiff_float: return encode_image_oiio(img, format, jpeg_quality);
    default: break;
  }
  if (img.width <= 0 || img.height <= 0) throw std::invalid_argument("cannot encode an empty image");
  // 8-bit rows, reused per thread (rank 0 encodes every frame).
  thread_local std::vector<uint8_t> bytes;
  bytes.resize(img.rgba.size());
  switch (format) {
    case ImageFormat::png:
      to_rgba8(img, bytes.data());
      return png_encode_deflate(bytes.data(), img.width, img.height, kPng);
    case ImageFormat::jpeg:
      // JPEG has no alpha: the colour is composited over black (premultiplied colour as is).
      quantize_over_black(img, bytes.data());
      return jpeg_encode_turbo(bytes.data(), img.width, img.height, jpeg_quality);
    case ImageFormat::webp: {
      // Lossy colour at the request's quality with lossless alpha (the browser's streaming format).
      to_rgba8(img, bytes.data());
      WebpOptions o;
      o.quality = static_cast<float>(std::clamp(jpeg_quality, 1, 100));
      o.method = kWebpMethod;
      return webp_encode(bytes.data(), img.width, img.height, o);
    }
    default: break;
  }
  throw std::invalid_argument("unknown image format");
}

void write_image(const Image& img, const std::string& path, int jpeg_quality) {
  std::vector<unsigned char> bytes = encode_image(img, format_from_path(path), jpeg_quality);
  std::ofstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error("cannot open '" + path + "' for writing");
  f.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  if (!f) throw std::runtime_error("writing '" + path + "' failed");
}

}  // namespace sw
