// pieces.h: rectangles of pixels on the wire, the `over` of partial images, and the shared merge step.
//
// A piece is a rectangle of float pixels packed as a PieceHeader followed by
// its rows (channels floats per pixel, premultiplied). Ranks crop what they
// send to the bounding box of their non-zero pixels: a zero pixel changes
// nothing under `over` (I + (1 - I_alpha) 0 = I) nor when added into a zero
// image, so cropping is exact. An empty rectangle is sent as no bytes.
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "composite/compositor.h"
#include "render/warp.h"

namespace sw {

// Rect Definition: pixels [x0, x1) x [y0, y1) (x = u or column, y = v or row).
struct Rect {
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;  // first pixel, one past the last

  bool empty() const { return x1 <= x0 || y1 <= y0; }
  int width() const { return x1 > x0 ? x1 - x0 : 0; }
  int height() const { return y1 > y0 ? y1 - y0 : 0; }
};
Rect intersect(Rect a, Rect b);
Rect unite(Rect a, Rect b);  // bounding box; an empty rectangle adds nothing

// On the wire before a piece's rows.
struct PieceHeader {
  int32_t x0, y0;          // global position of the first pixel
  int32_t width, height;   // pixels
  int32_t channels;        // floats per pixel (2, 4)
  int32_t reserved;        // zero (keeps the rows 8-byte aligned)
};

// PieceView Definition: a rectangle of pixels, packed bytes or inside an image.
struct PieceView {
  Rect rect;                       // global pixel rectangle
  int channels = 4;                // floats per pixel
  const uint8_t* bytes = nullptr;  // pixel (x0, y0)
  size_t row_stride = 0;           // bytes between rows
};

Rect window_rect(const IntermediateImage& img);
// Bounding box of the pixels with a non-zero channel inside `within`.
Rect nonzero_rect(const IntermediateImage& img, Rect within);
Rect nonzero_rect(const Image& img, Rect within);
// Appends a piece holding rectangle r (inside the image) to `out`.
void append_piece(std::vector<uint8_t>& out, const IntermediateImage& img, Rect r);
void append_piece(std::vector<uint8_t>& out, const Image& img, Rect r);
// Reads the piece at p (n bytes available); returns the bytes it takes. Throws on a malformed piece.
size_t read_piece(const uint8_t* p, size_t n, PieceView* v);
PieceView view_of(const IntermediateImage& img, Rect r);
PieceView view_of(const Image& img, Rect r);

// How a piece combines with the image it lands in (premultiplied colours).
enum class Blend {
  under,  // I <- I + (1 - I_alpha) P   (the piece lies behind)
  over,   // I <- P + (1 - P_alpha) I   (the piece lies in front)
  copy,   // I <- P
  max,    // I <- max(I, P) channel by channel (mip, minip: render/blend.h)
  add,    // I <- I + P                       (average: sums and weights)
};
// How a piece in front (over) or behind (under) joins the image under ctx's blend
// mode: `mode` itself for composite, the projection's merge (order-free) otherwise.
Blend depth_blend(const CompositeContext& ctx, Blend mode);
// The image the warp takes for `src`: src itself for composite, else its colours
// (classify_projection into ctx.buffers.classified).
const IntermediateImage& warp_source(CompositeContext& ctx, const IntermediateImage& src);
// Combines p into acc (p's rectangle must lie inside acc's window); `row` is scratch.
void blend_piece(IntermediateImage& acc, const PieceView& p, Blend mode, std::vector<float>& row);
// Adds an RGBA piece into the final image (exact for pixels that were zero).
void add_piece(Image& out, const PieceView& p, std::vector<float>& row);

// Sets img to the window, all pixels zero (capacity reused; the opaque links are not kept).
void clear_window(IntermediateImage& img, Rect r, int channels);
// Sizes the final image to W x H and zeroes it (capacity reused).
void clear_final(Image& img, int W, int H);

// Final pixels the warp of `inter` can write (a conservative bounding box, clipped to W x H).
Rect final_rect(const ViewFactorization& f, const IntermediateImage& inter, int W, int H);
// The same for any intermediate window (e.g. a module's region).
Rect final_rect(const ViewFactorization& f, Rect window, int W, int H);

// The final pixels module m owns: floor(u or v) in [final_lo, final_hi) along the cut axis.
WarpOwnership module_ownership(const Partition& p, const Module& m);

// The grid column of module m: the rank holding its final pixels (-1: none)
// and how many other non-empty slabs it has.
struct ColumnRoles {
  int owner = -1;   // rank holding the column's final pixels
  int others = 0;   // non-empty slabs of the column besides the owner
};
ColumnRoles column_roles(const Partition& p, const Module& m);

// Warps `src` with `own` into ctx.buffers.partial_final (all zero between calls),
// hands the bounding box of the non-zero warped pixels to `use` (not called when
// there is none), then zeroes the written box again. Adds the time to ctx.warp_ms.
void warp_owned_pixels(CompositeContext& ctx, const IntermediateImage& src, const WarpOwnership& own,
                       const std::function<void(const Image& warped, Rect nonzero)>& use);

// Appends the rows of rectangle r of an RGBA image laid out in final pixels
// (u0, v0 = column, row) as spans (render/warp.h WarpSpan) to `out`.
void append_spans(std::vector<uint8_t>& out, const IntermediateImage& img, Rect r);

// The gather of the merge step: ctx.buffers.send holds this rank's spans
// (rank 0's own pixels are already in ctx.image, which it has cleared); each
// rank sends them to rank 0 in one message (with ctx.append_carry's bytes),
// and rank 0 adds them into ctx.image.
// The spans of different ranks must not overlap (each final pixel has one owner).
void gather_final_spans(CompositeContext& ctx);

// The merge step shared by the merge strategies: `src` (this rank's image
// holding its owned pixels, or null) is warped with `own`, cropped and gathered
// at rank 0, which adds the pieces into ctx.image. Every final pixel is owned
// by exactly one rank, so the result is the serial warp bit for bit.
void merge_final_pixels(CompositeContext& ctx, const IntermediateImage* src, const WarpOwnership& own);

}  // namespace sw
