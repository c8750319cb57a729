// frame_memory.h: the per-request buffers of a render (intermediate and final images, compositing
// scratch): what one frame is estimated to need before it runs, and what the buffers hold afterwards.
//
// The buffers are kept per data set and reused frame after frame (no allocation per frame), so they
// grow to the largest frame asked for. The engine counts them in the memory limit (they dominate
// for large frames: a 8192x8192 float frame holds about 1.3 GB per rank, against 0.1-0.4 GB for the
// replica of a 256^3 volume), refuses a frame whose estimate does not fit beside its data set, and
// releases the buffers of the least recently used data sets first when over the limit.
#pragma once

#include <array>
#include <cstddef>

#include "composite/compositor.h"
#include "render/image.h"
#include "io/image_io.h"
#include "render/intermediate_image.h"

namespace sw {

// Upper bound of the bytes one rank's buffers hold after a width x height frame in `format` of a
// volume of `dims` on `ranks` ranks, for any view (tested against held_bytes for every method,
// format and P). It depends on the request and the dims only, so every rank computes the same.
size_t frame_buffer_estimate(int width, int height, ImageFormat format, std::array<int, 3> dims, int ranks);

// Bytes the buffers hold (their capacities).
size_t held_bytes(const IntermediateImage& img);
size_t held_bytes(const Image& img);
size_t held_bytes(const CompositeContext& ctx);

// Gives the buffers' memory back (the next frame allocates again).
void release(IntermediateImage& img);
void release(Image& img);
void release(CompositeContext& ctx);

}  // namespace sw
