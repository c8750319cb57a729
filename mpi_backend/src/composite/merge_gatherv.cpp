// merge_gatherv.cpp: merge of disjoint strips (Lin-Yang-Chung sec. 3.2): each rank warps what it owns, rank 0 gathers.
//
// Every rank warps its partial intermediate image with ownership of the final
// pixels whose floor(u) (or floor(v)) lies in [final_lo, final_hi), crops the
// result to the bounding box of its non-zero pixels (nothing when empty) and
// sends the boxes to rank 0 in one message (pieces.cpp: no collective, and
// the caller's figures may ride along), which adds them into a zero image. The strips tile the final image, so each pixel
// is the serial warp's value, bit for bit.
#include "composite/pieces.h"
#include "composite/strategies.h"

namespace sw {

void composite_merge_gatherv(CompositeContext& ctx) {
  const Partition& part = *ctx.partition;
  const Module& m = part.modules[ctx.comm->rank()];
  merge_final_pixels(ctx, m.owns_final ? ctx.partial : nullptr, module_ownership(part, m));
}

}  // namespace sw
