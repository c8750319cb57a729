// warp.h: the final 2D affine warp of the intermediate image (Lacroute & Levoy, sec. 3).
//
// Final pixel (c, r) takes the intermediate image bilinearly at
//     (u, v) = intermediate_from_image(c + 0.5, r + 0.5)
// reading pixels floor(u), floor(u)+1 and floor(v), floor(v)+1; pixels
// outside the intermediate window read as transparent.
#pragma once

#include <climits>
#include <cstdint>
#include <vector>

#include "render/image.h"
#include "render/intermediate_image.h"
#include "view/factorization.h"

namespace sw {

// Which final pixels a call writes. A rank that owns intermediate columns (or
// rows) [begin, end) writes the final pixels whose floor(u) (or floor(v)) lies
// there; the defaults own the whole plane. Ownership uses exactly the u, v the
// warp computes, so the strips of all ranks tile the image with no pixel lost
// or written twice.
struct WarpOwnership {
  int axis = 0;            // 0: strips along u, 1: along v
  int begin = INT_MIN;     // first owned intermediate column/row
  int end = INT_MAX;       // one past the last
};

// Intermediate coordinates of the centre of final pixel (c, r); the one
// formula every renderer and rank uses.
inline void intermediate_coords(const Affine2& intermediate_from_image, int c, int r, double* u, double* v) {
  intermediate_from_image.apply(c + 0.5, r + 0.5, u, v);
}

// A row's owned pixels in a packed span stream: this header, then c1 - c0 RGBA pixels.
struct WarpSpan {
  int32_t row;     // final image row
  int32_t c0, c1;  // columns [c0, c1)
};

// Warps `inter` into `out` (premultiplied RGBA; grey is replicated to RGB).
// Only owned pixels are written; pixel-row range [row_begin, row_end).
// `content`, when given, holds every non-zero pixel of `inter` (CompositeStats::written):
// final pixels with no tap in it would be zero and are not written (`out` holds zeros there).
void warp_intermediate(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own,
                       Image& out, int row_begin = 0, int row_end = INT_MAX, const RowSpans* content = nullptr);
// The same image written whole: every pixel of `out` is set (zero where no tap has content), so
// `out` may come unfilled (Image::Uninitialized); whole ownership, every row.
void warp_whole_image(const IntermediateImage& inter, const ViewFactorization& f, Image& out,
                      const RowSpans* content = nullptr);
// The same pixels, appended to `out` as spans (WarpSpan + pixels) of a width x height
// final image: what a rank sends of its share, without a full-size image to clear.
// The owned pixels of a row are one interval of columns (floor(u) is monotone along a row).
// `content` as in warp_intermediate (every call below takes it): pixels with no tap in it are not
// computed, so they are left out of the spans (they would be zero) or keep the frame's value.
void warp_owned_spans(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own, int width,
                      int height, int row_begin, int row_end, std::vector<uint8_t>* out,
                      const RowSpans* content = nullptr);
// The same spans as 8-bit pixels (WarpSpan + straight RGBA8, over `background` when
// given: rgba8_from_pixels), each row converted as it is warped: the bytes of
// warp_owned_spans followed by that conversion of every span, without the float stream.
void warp_owned_rgba8_spans(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own,
                            int width, int height, int row_begin, int row_end, const Vec3* background,
                            std::vector<uint8_t>* out, const RowSpans* content = nullptr);
// The same pixels written straight into `frame`, a width x height straight RGBA8 image
// (row-major) that holds the background's value (rgba8_from_pixels of a zero pixel) where
// nothing is warped: each owned pixel of every row computed, the rest untouched. The
// bytes warp_owned_rgba8_spans' spans copied into that frame give.
void warp_owned_rgba8(const IntermediateImage& inter, const ViewFactorization& f, const WarpOwnership& own, int width,
                      int height, int row_begin, int row_end, const Vec3* background, uint8_t* frame,
                      const RowSpans* content = nullptr);

}  // namespace sw
