// image_encoders.h: the encoder variants behind encode_image (io/image_io.h), each callable on
// its own so that bench/bench_encode.cpp can time them side by side and the tests can round-trip them.
//
// Inputs are 8-bit rows, row 0 on top, tightly packed (stride = 4 * width):
//   straight RGBA (to_rgba8, render/image.h) for PNG and WebP;
//   RGBX (render/image.h's quantize_over_black; X is ignored) for JPEG.
// encode_image picks one variant per wire format; the choice and its figures are in
// results/bench/encode.md.
#pragma once

#include <cstdint>
#include <vector>

#include "render/image.h"
#include "io/image_io.h"

namespace sw {

// PNG Definition: the per-row filter of our own writer (PNG spec 1.2, section 6).
enum class PngFilter {
  none,      // type 0: the bytes as they are
  sub,       // type 1: minus the pixel to the left
  up,        // type 2: minus the pixel above
  paeth,     // type 4: minus the Paeth predictor of left, above, upper left
  adaptive,  // per row, the one of none/sub/up/paeth with the least sum of |signed byte| (libpng's heuristic)
};
const char* png_filter_name(PngFilter f);

// Who writes the IDAT's zlib stream.
enum class PngDeflate {
  libdeflate,  // libdeflate at PngOptions::level (LZ77 string matching)
  runs,        // io/deflate_runs.h: Huffman-coded literals and runs of zeros only (level ignored)
};
const char* png_deflate_name(PngDeflate d);

struct PngOptions {
  int level = 1;                   // libdeflate compression level, 0..12 (0 = stored)
  PngFilter filter = PngFilter::up;
  PngDeflate deflate = PngDeflate::libdeflate;
};

// Our PNG writer: signature, IHDR (8-bit RGBA), one IDAT (zlib stream by libdeflate or deflate_runs),
// IEND; CRC-32 by libdeflate_crc32. Straight RGBA in, so a decoder returns exactly these bytes.
std::vector<unsigned char> png_encode_deflate(const uint8_t* rgba, int width, int height, const PngOptions& o);

// libspng's encoder (zlib inside, its own adaptive filter choice); level as zlib's 0..9, -1 = its default.
std::vector<unsigned char> png_encode_spng(const uint8_t* rgba, int width, int height, int level);

// libjpeg-turbo's TurboJPEG API from RGBX rows, 4:2:0 chroma (libjpeg's and OpenImageIO's default),
// accurate integer DCT; quality 1..100.
std::vector<unsigned char> jpeg_encode_turbo(const uint8_t* rgbx, int width, int height, int quality);

struct WebpOptions {
  bool lossless = false;           // VP8L (exact RGBA, colour under alpha 0 kept) or VP8 + lossless alpha
  float quality = 80;              // lossy: quality 0..100; lossless: effort 0..100
  int method = 0;                  // 0 (fastest) .. 6 (smallest)
};
// libwebp's advanced API on one thread, straight RGBA in.
std::vector<unsigned char> webp_encode(const uint8_t* rgba, int width, int height, const WebpOptions& o);

// The previous encoders through OpenImageIO, from the float image, conversion included, exactly as
// encode_image did them before (kept for TIFF and as the benchmark's baseline):
//   png: to_rgba8 + libpng via OIIO at zlib level `png_level`;
//   jpeg: scalar lround conversion to RGB over black + libjpeg via OIIO at `jpeg_quality`;
//   tiff_float: straight float RGBA.
std::vector<unsigned char> encode_image_oiio(const Image& img, ImageFormat format, int jpeg_quality,
                                             int png_level = 2);

}  // namespace sw
