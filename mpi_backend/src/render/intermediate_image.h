// intermediate_image.h: the sheared-space (u, v) image that slices composite into.
//
// Float, premultiplied; `channels` is 2 (grey: L, A) or 4 (R, G, B, A), alpha
// last. It may be a window [u0, u0+width) x [v0, v0+height) of the full
// intermediate image (a rank's part); coordinates passed in are global.
//
// Opaque-pixel skipping (Lacroute & Levoy sec. 4.2): each row keeps one bit
// per pixel, set while the pixel is open (not yet opaque). The next open
// pixel, the end of an open stretch or whether a range holds any open pixel
// are a few word scans (64 pixels a word) with no pointer chasing, and a
// block of pixels reads its open mask with one shift.
#pragma once

#include <algorithm>
#include <climits>
#include <cstdint>
#include <cstring>
#include <vector>

namespace sw {

// RowSpans Definition: per local row y of an intermediate image, the columns
// [lo[y], hi[y]) a compositor may have written (lo >= hi: none), so that the
// rest of the row is known to be zero.
struct RowSpans {
  std::vector<int32_t> lo, hi;

  void none(int h) { lo.assign(size_t(h), INT32_MAX), hi.assign(size_t(h), INT32_MIN); }
  void all(int h, int w) { lo.assign(size_t(h), 0), hi.assign(size_t(h), w); }
};

// IntermediateImage Definition
struct IntermediateImage {
  int u0 = 0, v0 = 0;                  // global coordinates of pixel (0, 0)
  int width = 0, height = 0;           // window size in pixels
  int channels = 4;                    // 2 (grey) or 4 (rgb), alpha last
  std::vector<float> pixels;           // width*height*channels, premultiplied
  std::vector<uint64_t> open_bits;     // per row open_words(): bit x set = local pixel x open; bit `width` is
                                       // always set (a sentinel: scans stop there), bits past it clear

  // Words per row: pixels [0, width] and one more word, so any pixel's word
  // and the one after it can be read together.
  int open_words() const { return (width + 64) / 64 + 1; }

  void reset(int u0_, int v0_, int w, int h, int ch) {
    u0 = u0_;
    v0 = v0_;
    width = w;
    height = h;
    channels = ch;
    pixels.assign(size_t(w) * h * ch, 0.0f);  // reuses capacity: no allocation per frame once sized
    reset_open_bits();
  }
  // As reset, where every pixel outside `dirty` is zero already (this image
  // as a previous frame left it, having written only inside `dirty`): only
  // `dirty` is cleared, in the old size, and the vector then resized, which
  // zeroes only what it grows by.
  void reset_zero_outside(int u0_, int v0_, int w, int h, int ch, const RowSpans& dirty) {
    if (pixels.size() != size_t(width) * height * channels || dirty.lo.size() != size_t(height)) {
      pixels.assign(pixels.size(), 0.0f);  // not the layout `dirty` speaks of: all of it
    } else {
      for (int y = 0; y < height; ++y) {
        const int x0 = std::max(dirty.lo[y], 0), x1 = std::min(dirty.hi[y], width);
        if (x0 < x1) std::memset(row(y) + size_t(x0) * channels, 0, size_t(x1 - x0) * channels * sizeof(float));
      }
    }
    u0 = u0_;
    v0 = v0_;
    width = w;
    height = h;
    channels = ch;
    pixels.resize(size_t(w) * h * ch, 0.0f);
    reset_open_bits();
  }
  // Room for a w x h window of ch channels, with its pages written once (zeros), the image itself
  // unchanged: a later reset or reset_zero_outside within it allocates nothing and faults no page in.
  // (A partial image that grew on the frame turning to another axis was allocated anew and faulted
  // in on that frame.)
  void prepare(int w, int h, int ch) {
    touch(pixels, size_t(w) * h * ch);
    touch(open_bits, size_t((w + 64) / 64 + 1) * h);
  }
  template <class V>
  static void touch(V& v, size_t n) {
    if (v.capacity() >= n) return;
    const size_t size = v.size();
    v.resize(n);  // the old elements copied, the new ones zeroed
    v.resize(size);
  }
  // Every pixel open, up to the sentinel.
  void reset_open_bits() {
    const int nw = open_words();
    open_bits.assign(size_t(nw) * height, 0);
    for (int r = 0; r < height; ++r) {
      uint64_t* bits = open_row(r);
      for (int i = 0; i < (width + 1) / 64; ++i) bits[i] = ~uint64_t(0);
      bits[(width + 1) / 64] = (uint64_t(1) << ((width + 1) % 64)) - 1;  // pixels up to the sentinel
    }
  }
  float* row(int v_local) { return &pixels[size_t(v_local) * width * channels]; }
  const float* row(int v_local) const { return &pixels[size_t(v_local) * width * channels]; }
  uint64_t* open_row(int v_local) { return &open_bits[size_t(v_local) * open_words()]; }
  const uint64_t* open_row(int v_local) const { return &open_bits[size_t(v_local) * open_words()]; }

  bool is_open(int v_local, int x) const { return (open_row(v_local)[x >> 6] >> (x & 63)) & 1; }
  // Marks pixel x (0 <= x < width) open or opaque.
  void set_open(int v_local, int x, bool open) {
    uint64_t& word = open_row(v_local)[x >> 6];
    const uint64_t bit = uint64_t(1) << (x & 63);
    word = open ? (word | bit) : (word & ~bit);
  }
};

// First set bit at or after position p (bits of `w`, 64 a word); the caller
// guarantees one exists (for open rows: the sentinel at `width`).
inline int next_set_bit(const uint64_t* w, int p) {
  int i = p >> 6;
  uint64_t word = w[i] & (~uint64_t(0) << (p & 63));
  while (word == 0) word = w[++i];
  return i * 64 + __builtin_ctzll(word);
}

// First clear bit at or after position p; the caller guarantees one exists
// (for open rows: every bit past the sentinel).
inline int next_clear_bit(const uint64_t* w, int p) {
  int i = p >> 6;
  uint64_t word = ~w[i] & (~uint64_t(0) << (p & 63));
  while (word == 0) word = ~w[++i];
  return i * 64 + __builtin_ctzll(word);
}

// First open pixel at or after x in a row (width when none).
inline int first_open(const IntermediateImage& img, int v_local, int x) {
  return next_set_bit(img.open_row(v_local), x);
}

}  // namespace sw
