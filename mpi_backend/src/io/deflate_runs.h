// deflate_runs.h: a zlib stream (RFC 1950 / 1951) of literal bytes and runs of zero bytes, for PNG's
// filtered rows: one dynamic-Huffman block, no string matching.
//
// Rendered frames are mostly transparent: with the PNG `up` filter three quarters of the filtered bytes
// of a CThead frame are zero, in long runs (the background) and alone (smooth colour). A general LZ77
// matcher (libdeflate level 1 and 2) hashes every position and spends most of a 512x512 frame's
// encode there; this coder only finds runs of zeros (8 bytes at a time) and Huffman-codes the rest:
//   a run of at least kMinZeroRun zeros -> the literal 0, then matches at distance 1 (lengths 3..258);
//   every other byte                    -> a literal.
// The code lengths come from the exact histogram of those symbols (two passes over the data), limited
// to 15 bits; the stream decodes with any inflater (zlib, the browsers'); tests in deflate_runs_test.cpp.
#pragma once

#include <cstddef>
#include <cstdint>

namespace sw {

// Bytes zlib_compress_runs may write for n input bytes (its output buffer must hold this many).
size_t zlib_runs_bound(size_t n);

// Writes the zlib stream of in[0, n) at `out` (zlib_runs_bound(n) bytes) and returns its length.
size_t zlib_compress_runs(const uint8_t* in, size_t n, uint8_t* out);

}  // namespace sw
