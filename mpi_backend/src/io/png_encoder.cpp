// png_encoder.cpp: our PNG writer (row filters + libdeflate) and libspng's encoder, 8-bit straight RGBA.
#include <libdeflate.h>
#include <spng.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <stdexcept>
#include <string>

#include "io/deflate_runs.h"
#include "io/image_encoders.h"

namespace sw {

const char* png_filter_name(PngFilter f) {
  switch (f) {
    case PngFilter::none: return "none";
    case PngFilter::sub: return "sub";
    case PngFilter::up: return "up";
    case PngFilter::paeth: return "paeth";
    case PngFilter::adaptive: return "adaptive";
  }
  return "none";
}

const char* png_deflate_name(PngDeflate d) { return d == PngDeflate::runs ? "runs" : "libdeflate"; }

namespace {

constexpr int kBpp = 4;  // bytes per pixel: RGBA8

// PNG Helpers
void put_be32(unsigned char* p, uint32_t v) {
  p[0] = static_cast<unsigned char>(v >> 24);
  p[1] = static_cast<unsigned char>(v >> 16);
  p[2] = static_cast<unsigned char>(v >> 8);
  p[3] = static_cast<unsigned char>(v);
}

// A chunk is length (of data), type, data, CRC-32 of type + data; `at` points at its length field
// and the data is already in place after the type.
size_t finish_chunk(unsigned char* at, const char type[4], size_t data_len) {
  put_be32(at, static_cast<uint32_t>(data_len));
  std::memcpy(at + 4, type, 4);
  const uint32_t crc = libdeflate_crc32(0, at + 4, 4 + data_len);
  put_be32(at + 8 + data_len, crc);
  return 12 + data_len;
}

// One compressor per level and thread (allocating one costs more than a small frame's encode).
libdeflate_compressor* compressor(int level) {
  struct Free {
    void operator()(libdeflate_compressor* c) const { libdeflate_free_compressor(c); }
  };
  thread_local std::unique_ptr<libdeflate_compressor, Free> cached[13];
  if (level < 0 || level > 12) throw std::invalid_argument("PNG deflate level must be in [0, 12] (got " + std::to_string(level) + ")");
  if (!cached[level]) {
    cached[level].reset(libdeflate_alloc_compressor(level));
    if (!cached[level]) throw std::runtime_error("libdeflate_alloc_compressor failed");
  }
  return cached[level].get();
}

// Row Filters: out[i] = x[i] - predictor(a = left, b = above, c = upper left), bytes mod 256; the
// predictor reads the unfiltered rows only, so every byte is independent and the loops vectorize.
void filter_sub(const uint8_t* x, size_t n, uint8_t* out) {
  for (size_t i = 0; i < kBpp && i < n; ++i) out[i] = x[i];
  for (size_t i = kBpp; i < n; ++i) out[i] = static_cast<uint8_t>(x[i] - x[i - kBpp]);
}

void filter_up(const uint8_t* x, const uint8_t* above, size_t n, uint8_t* out) {
  for (size_t i = 0; i < n; ++i) out[i] = static_cast<uint8_t>(x[i] - above[i]);
}

// Paeth predictor (PNG 1.2 section 6.6): of a, b, c the one nearest p = a + b - c, ties to a then b.
inline uint8_t paeth(int a, int b, int c) {
  const int pa = std::abs(b - c), pb = std::abs(a - c), pc = std::abs(a + b - 2 * c);
  return static_cast<uint8_t>(pa <= pb && pa <= pc ? a : pb <= pc ? b : c);
}

void filter_paeth(const uint8_t* x, const uint8_t* above, size_t n, uint8_t* out) {
  for (size_t i = 0; i < kBpp && i < n; ++i) out[i] = static_cast<uint8_t>(x[i] - above[i]);  // a = c = 0
  // paeth() in 16-bit lanes, without branches: the compiler vectorizes this loop.
  for (size_t i = kBpp; i < n; ++i) {
    const int16_t a = x[i - kBpp], b = above[i], c = above[i - kBpp];
    const int16_t pa = static_cast<int16_t>(std::abs(b - c)), pb = static_cast<int16_t>(std::abs(a - c));
    const int16_t pc = static_cast<int16_t>(std::abs(a + b - 2 * c));
    const int16_t pred = (pa <= pb) & (pa <= pc) ? a : pb <= pc ? b : c;
    out[i] = static_cast<uint8_t>(x[i] - pred);
  }
}

// libpng's heuristic: the filtered row whose bytes, read as signed, have the least sum of magnitudes.
uint64_t cost(const uint8_t* f, size_t n) {
  uint64_t s = 0;
  for (size_t i = 0; i < n; ++i) s += static_cast<uint64_t>(std::abs(static_cast<int>(static_cast<int8_t>(f[i]))));
  return s;
}

// Writes filter byte + filtered row at `out` (1 + n bytes); `scratch` holds 3 * n bytes.
void filter_row(PngFilter f, const uint8_t* x, const uint8_t* above, size_t n, uint8_t* out, uint8_t* scratch) {
  switch (f) {
    case PngFilter::none:
      out[0] = 0;
      std::memcpy(out + 1, x, n);
      return;
    case PngFilter::sub:
      out[0] = 1;
      filter_sub(x, n, out + 1);
      return;
    case PngFilter::up:
      out[0] = 2;
      filter_up(x, above, n, out + 1);
      return;
    case PngFilter::paeth:
      out[0] = 4;
      filter_paeth(x, above, n, out + 1);
      return;
    case PngFilter::adaptive: {
      uint8_t* cand[3] = {scratch, scratch + n, scratch + 2 * n};
      filter_sub(x, n, cand[0]);
      filter_up(x, above, n, cand[1]);
      filter_paeth(x, above, n, cand[2]);
      const uint8_t types[4] = {0, 1, 2, 4};
      const uint8_t* rows[4] = {x, cand[0], cand[1], cand[2]};
      int best = 0;
      uint64_t best_cost = cost(x, n);
      for (int k = 1; k < 4; ++k) {
        const uint64_t c = cost(rows[k], n);
        if (c < best_cost) best = k, best_cost = c;
      }
      out[0] = types[best];
      std::memcpy(out + 1, rows[best], n);
      return;
    }
  }
}

}  // namespace

// Our PNG Writer
std::vector<unsigned char> png_encode_deflate(const uint8_t* rgba, int width, int height, const PngOptions& o) {
  if (width <= 0 || height <= 0) throw std::invalid_argument("PNG needs a positive size");
  const size_t row = size_t(width) * kBpp;
  // The filtered image: per row a filter type byte and the filtered bytes (zlib's input).
  thread_local std::vector<uint8_t> filtered, scratch, zero_row;
  filtered.resize(size_t(height) * (row + 1));
  if (o.filter == PngFilter::adaptive) scratch.resize(3 * row);
  if (zero_row.size() < row) zero_row.assign(row, 0);
  for (int r = 0; r < height; ++r) {
    const uint8_t* x = rgba + size_t(r) * row;
    const uint8_t* above = r > 0 ? x - row : zero_row.data();  // the row above the first is zero
    filter_row(o.filter, x, above, row, &filtered[size_t(r) * (row + 1)], scratch.data());
  }

  static const unsigned char kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  const size_t ihdr_at = 8, idat_at = ihdr_at + 12 + 13;
  // The zlib stream first, into a buffer kept per thread; then the file at its exact size.
  thread_local std::vector<uint8_t> z;
  size_t z_len = 0;
  if (o.deflate == PngDeflate::runs) {
    z.resize(std::max(z.size(), zlib_runs_bound(filtered.size())));
    z_len = zlib_compress_runs(filtered.data(), filtered.size(), z.data());
  } else {
    libdeflate_compressor* c = compressor(o.level);
    z.resize(std::max(z.size(), libdeflate_zlib_compress_bound(c, filtered.size())));
    z_len = libdeflate_zlib_compress(c, filtered.data(), filtered.size(), z.data(), z.size());
    if (z_len == 0) throw std::runtime_error("libdeflate_zlib_compress failed");
  }
  std::vector<unsigned char> png(idat_at + 12 + z_len + 12);
  std::memcpy(png.data(), kSignature, 8);
  // IHDR: width, height, bit depth 8, colour type 6 (RGBA), deflate, adaptive filtering, no interlace.
  unsigned char* ihdr = &png[ihdr_at + 8];
  put_be32(ihdr, static_cast<uint32_t>(width));
  put_be32(ihdr + 4, static_cast<uint32_t>(height));
  const unsigned char rest[5] = {8, 6, 0, 0, 0};
  std::memcpy(ihdr + 8, rest, 5);
  finish_chunk(&png[ihdr_at], "IHDR", 13);
  // IDAT: the zlib stream.
  std::memcpy(&png[idat_at + 8], z.data(), z_len);
  const size_t iend_at = idat_at + finish_chunk(&png[idat_at], "IDAT", z_len);
  finish_chunk(&png[iend_at], "IEND", 0);
  return png;
}

// libspng
std::vector<unsigned char> png_encode_spng(const uint8_t* rgba, int width, int height, int level) {
  struct Free {
    void operator()(spng_ctx* c) const { spng_ctx_free(c); }
  };
  std::unique_ptr<spng_ctx, Free> ctx(spng_ctx_new(SPNG_CTX_ENCODER));
  if (!ctx) throw std::runtime_error("spng_ctx_new failed");
  spng_set_option(ctx.get(), SPNG_ENCODE_TO_BUFFER, 1);
  if (level >= 0) spng_set_option(ctx.get(), SPNG_IMG_COMPRESSION_LEVEL, level);
  spng_ihdr ihdr{};
  ihdr.width = static_cast<uint32_t>(width);
  ihdr.height = static_cast<uint32_t>(height);
  ihdr.bit_depth = 8;
  ihdr.color_type = SPNG_COLOR_TYPE_TRUECOLOR_ALPHA;
  int err = spng_set_ihdr(ctx.get(), &ihdr);
  const size_t len = size_t(width) * height * kBpp;
  if (!err) err = spng_encode_image(ctx.get(), rgba, len, SPNG_FMT_PNG, SPNG_ENCODE_FINALIZE);
  size_t size = 0;
  void* buf = err ? nullptr : spng_get_png_buffer(ctx.get(), &size, &err);
  if (err || !buf) throw std::runtime_error(std::string("libspng encoding failed: ") + spng_strerror(err));
  std::vector<unsigned char> out(static_cast<unsigned char*>(buf), static_cast<unsigned char*>(buf) + size);
  std::free(buf);
  return out;
}

}  // namespace sw
