// frame_memory.cpp: estimate and accounting of a render's per-request buffers.
#include "engine/frame_memory.h"

#include <algorithm>
#include <vector>

namespace sw {

namespace {

template <class T, class A>
size_t capacity_bytes(const std::vector<T, A>& v) {
  return v.capacity() * sizeof(T);
}

template <class T, class A>
void free_vector(std::vector<T, A>& v) {
  std::vector<T, A>().swap(v);  // clear() keeps the capacity
}

}  // namespace

size_t frame_buffer_estimate(int width, int height, ImageFormat format, std::array<int, 3> dims, int ranks) {
  const size_t pixels = size_t(width) * height;
  const size_t rgba_float = 4 * sizeof(float);
  // Final-image side, per pixel: at most three float RGBA frames at once on the busiest rank (of
  // the float image on rank 0, this rank's warped pixels before cropping, its warped float spans
  // and the gathered spans sent or received), and for 8-bit replies the RGBA8 frame and its 8-bit
  // spans. Measured (engine_test, every method, format and background at P = 1..3): at most 38
  // bytes per pixel held, intermediate image included; a 8192 x 8192 float frame held 1.3 GB
  // per rank (issue 10), 19 bytes per pixel.
  // Rank 0 also holds the encoded reply and the transport's copy of it while it is sent (at most
  // the raw frame: 16 bytes a pixel for float replies, 4 for the others). Measured through the
  // service (scripts/reliability_probe.py): a 8192 x 8192 float frame raised a rank's peak RSS by
  // 4.4 GB, 69 bytes a pixel.
  const size_t reply = encodes_from_rgba8(format) || format == ImageFormat::jpeg ? 4 : rgba_float;
  const size_t per_pixel = 3 * rgba_float + (encodes_from_rgba8(format) ? 2 * 4 : 0) + 2 * reply;
  // Intermediate-image side, for any principal axis: a sheared slice moves by at most one pixel per
  // slice (|shear| <= 1), so the intermediate image is at most (n_i + n_k + 2) x (n_j + n_k + 2),
  // bounded by the two largest dims: this rank's partial image, a full-size one of the compositors
  // that assemble one, and the pieces rank 0 receives (up to one per rank).
  std::sort(dims.begin(), dims.end());
  const size_t side = size_t(dims[2]) + dims[1] + 2;
  const size_t inter = side * side * rgba_float + side * ((side + 64) / 64 + 1) * sizeof(uint64_t);
  return pixels * per_pixel + inter * (2 + size_t(ranks));
}

size_t held_bytes(const IntermediateImage& img) { return capacity_bytes(img.pixels) + capacity_bytes(img.open_bits); }

size_t held_bytes(const Image& img) { return capacity_bytes(img.rgba); }

size_t held_bytes(const CompositeContext& ctx) {
  const CompositeBuffers& b = ctx.buffers;
  return held_bytes(ctx.image) + capacity_bytes(ctx.rgba8) + capacity_bytes(b.send) + capacity_bytes(b.recv) +
         capacity_bytes(b.counts) + capacity_bytes(b.row) + capacity_bytes(b.ranks) + capacity_bytes(b.offsets) +
         held_bytes(b.inter) + held_bytes(b.partial_final);
}

void release(IntermediateImage& img) {
  free_vector(img.pixels);
  free_vector(img.open_bits);
  img.width = img.height = 0;
}

void release(Image& img) {
  free_vector(img.rgba);
  img.width = img.height = 0;
}

void release(CompositeContext& ctx) {
  CompositeBuffers& b = ctx.buffers;
  release(ctx.image);
  free_vector(ctx.rgba8);
  ctx.rgba8_ready = false;
  free_vector(b.send);
  free_vector(b.recv);
  free_vector(b.counts);
  free_vector(b.row);
  free_vector(b.ranks);
  free_vector(b.offsets);
  release(b.inter);
  release(b.partial_final);
}

}  // namespace sw
