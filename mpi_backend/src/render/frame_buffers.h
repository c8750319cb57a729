// frame_buffers.h: recycled reply-image buffers.
//
// A 512x512 RGBA8 frame is 1 MiB. Rank 0 hands each frame's bytes to ZeroMQ without
// a copy (pool/zmq_request_source.cpp), so the buffer leaves the engine every frame;
// a fresh vector each time cost an allocation and a zero fill of the whole frame on
// the critical path. The I/O thread gives a sent buffer back here, and the next frame
// takes it again: in a steady orbit no frame allocates.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace sw {

// A buffer of `bytes` bytes whose contents are unspecified (a recycled one, when one
// big enough is there; only bytes beyond its previous size are zeroed).
std::vector<uint8_t> take_frame_buffer(size_t bytes);

// Keeps `buffer` for a later take (thread-safe: called from ZeroMQ's I/O thread). At
// most a few are kept, the biggest; the rest are freed.
void give_back_frame_buffer(std::vector<uint8_t>&& buffer);

}  // namespace sw
