// image.h: the final image (float RGBA, premultiplied alpha) and 8-bit conversion.
#pragma once

#include <cstdint>
#include <vector>

#include "geom/vec.h"
#include "render/default_init_allocator.h"

namespace sw {

// Image Definition: row 0 at the top, 4 floats per pixel (r*a, g*a, b*a, a).
struct Image {
  int width = 0, height = 0;   // pixels
  std::vector<float, DefaultInitAllocator<float>> rgba;  // width*height*4, premultiplied, each in [0, 1]

  struct Uninitialized {};
  Image() = default;
  Image(int w, int h) : width(w), height(h), rgba(size_t(w) * h * 4, 0.0f) {}
  // Pixels unspecified: for a writer that sets every one (warp_whole_image), without the zero fill.
  Image(int w, int h, Uninitialized) : width(w), height(h), rgba(size_t(w) * h * 4) {}
  float* pixel(int c, int r) { return &rgba[(size_t(r) * width + c) * 4]; }
  const float* pixel(int c, int r) const { return &rgba[(size_t(r) * width + c) * 4]; }
};

// Composites `img` over an opaque background colour: result alpha is 1.
void composite_over_background(Image& img, Vec3 background);

// 8-bit straight-alpha RGBA (what PNG and the wire's raw format carry).
// Rounds to nearest; premultiplied colour is divided by alpha first.
std::vector<uint8_t> to_rgba8(const Image& img);
// The same into out[0 .. 4 * pixels) (no allocation).
void to_rgba8(const Image& img, uint8_t* out);
// The same for n pixels at px (premultiplied RGBA floats), composited over an opaque
// background first when one is given (composite_over_background's formula): the one
// conversion every path uses, so a rank's pixels convert exactly as the whole image does.
void rgba8_from_pixels(const float* px, size_t n, const Vec3* background, uint8_t* out);
// Every float of the image clamped to [0, 1] and rounded as to_rgba8 rounds, premultiplied
// colour as is: the image over black, alpha in byte 3 (what JPEG's RGBX input takes).
void quantize_over_black(const Image& img, uint8_t* out);

}  // namespace sw
