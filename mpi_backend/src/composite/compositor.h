// compositor.h: the compositing interface: every strategy has the one signature CompositeFn (IceT style).
//
// After each rank has rendered its module's partial intermediate image
// (engine/module_render.h), a strategy combines them into the final image on
// rank 0. Strategies, one file each, chosen by name in select.cpp (the only
// place that switches on them):
//   merge_gatherv      merge partitions (sheared, 1d, 1d-balanced): each rank warps the final
//                      pixels it owns, rank 0 gathers the boxes; bit-identical to the serial renderer
//   over_gather        over partitions (volume; also slice): rank 0 gathers the partial intermediate
//                      images and composites them in front-to-back order, then warps
//   binary_swap        binary-swap partitions (slice; also volume): binary swap (Ma et al.) on the
//                      full-size intermediate images in depth order, any P (extra ranks folded
//                      first), then a gather of the pieces at rank 0, which warps
//   column_over_merge  over_then_merge partitions (2d, 2d-balanced; also merge): `over` down each
//                      grid column at its owner, which warps its strip; the strips merge at rank 0
//   column_warp_over   over_then_merge partitions, in the paper's order (sec. 4.2): every rank warps
//                      its own partial image for its column's strip, the owner composites the warped
//                      pieces with `over`, the strips merge at rank 0; NOT exact (the bilinear warp does
//                      not commute with `over`): offered to measure the paper's error (Pv = 1: exact)
//   automatic          picks by the partition's compositing kind
// Ranks whose partial image is empty send nothing; P = 1 communicates nothing.
// Projection blend modes (ctx.projection) merge the partial images by max
// (mip, minip: exact) or by sum (average: exact up to float regrouping) wherever
// `composite` uses `over`, and classify the merged image before its warp; every
// strategy but column_warp_over (which warps before it merges) supports them.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "comm/communicator.h"
#include "partition/partition.h"
#include "render/blend.h"
#include "render/image.h"
#include "render/intermediate_image.h"
#include "view/factorization.h"

namespace sw {

// Buffers a strategy reuses from frame to frame (sized on the first frame).
struct CompositeBuffers {
  std::vector<uint8_t> send;           // packed pieces this rank sends
  std::vector<uint8_t> recv;           // packed pieces received
  std::vector<size_t> counts;          // bytes per rank of a gatherv
  std::vector<float> row;              // one unpacked row
  std::vector<int> ranks;              // ranks in depth order
  std::vector<size_t> offsets;         // start of each rank's block in recv
  IntermediateImage inter;             // a full-size or column intermediate image
  IntermediateImage classified;        // projection modes: the colours of the image about to be warped
  Image partial_final;                 // this rank's warped pixels before cropping (all zero between frames)
};

// CompositeContext Definition: inputs, outputs and scratch of one frame's compositing.
struct CompositeContext {
  // Inputs, set by the caller every frame.
  Communicator* comm = nullptr;                 // the ranks; rank r rendered module r
  const Partition* partition = nullptr;         // the partition the partial images follow
  const ViewFactorization* f = nullptr;         // the view
  const IntermediateImage* partial = nullptr;   // this rank's partial intermediate image (module window)
  const RowSpans* partial_content = nullptr;    // optional: per local row of *partial, columns holding every
                                                // non-zero pixel of it (what its composite wrote): the merge
                                                // strategies' warps skip the final pixels with no tap there
  int width = 0, height = 0;                    // final image size (pixels)
  bool want_rgba8 = false;                      // the reply is 8-bit (image_io encodes_from_rgba8): merge
                                                // strategies may assemble `rgba8` instead of `image`
  const Vec3* background = nullptr;             // with want_rgba8: composited under each pixel first
  // Optional, the same on every rank; merge strategies only (the others ignore it): bytes each rank
  // but 0 sends rank 0 in the one message of its final pixels, appended to `out` right before it
  // sends (after its warp: what ctx then says of this rank's frame is complete but for the send).
  std::function<void(const CompositeContext& ctx, std::vector<uint8_t>& out)> append_carry;
  Projection projection;                        // a projection blend mode (render/blend.h): the partial images
                                                // merge by max or sum and are classified before the warp
  // Outputs.
  Image image;                                  // final image on rank 0 (premultiplied RGBA); others untouched
  std::vector<uint8_t> rgba8;                   // or, when rgba8_ready, the final image on rank 0 as straight
  bool rgba8_ready = false;                     // RGBA8, background included (each rank converted its pixels)
  bool carry_delivered = false;                 // append_carry's bytes went to rank 0 with the pixels (P > 1)
  std::vector<std::vector<uint8_t>> carried;    // rank 0, when delivered: carried[q] from rank q >= 1
  uint64_t bytes_sent = 0;                      // payload bytes this rank sent in this frame
  double warp_ms = 0;                           // intermediate -> final image (this rank)
  double composite_ms = 0;                      // `over` and placement of received pixels (this rank)
  // Scratch.
  CompositeBuffers buffers;                     // reused across frames
};

// The one signature every strategy implements (one per file).
using CompositeFn = void (*)(CompositeContext& ctx);

// CompositeStrategy Definition: a strategy chosen by name (select.cpp).
struct CompositeStrategy {
  std::string name;          // one of composite_strategy_names()
  CompositeFn run = nullptr; // the strategy

  // Throws std::invalid_argument listing the valid names for an unknown name.
  static CompositeStrategy create(const std::string& name);
  // True when the strategy reproduces partitions combined this way.
  bool supports(Compositing c) const;
  // Checks the context and support (std::invalid_argument), clears the outputs,
  // runs the strategy and fills bytes_sent.
  void operator()(CompositeContext& ctx) const;
};

// The strategy registry (select.cpp): every strategy's name, automatic first (the schema's enum "compositing").
std::vector<std::string> composite_strategy_names();
// False for strategies that trade exactness for speed (column_warp_over): the
// exactness tests skip them, their error is measured instead.
bool composite_strategy_exact(const std::string& name);
// The strategy automatic runs for partitions combined this way.
CompositeFn composite_strategy_for(Compositing c);
// CompositeStrategy::create(name)(ctx).
void composite(const std::string& name, CompositeContext& ctx);

}  // namespace sw
