// over_gather.cpp: overlapping partial intermediate images gathered at rank 0, `over` in depth order, one warp.
//
// Volume partitioning (Amin et al.): the blocks' partial images overlap near
// the cuts. Each rank sends the bounding box of its non-zero intermediate
// pixels (nothing when there is none); rank 0 composites the boxes front to
// back in the modules' front_to_back_order,
//     I <- I + (1 - I_alpha) P_m,
// over the union of the boxes and warps the result once. Equal to the serial
// renderer up to float rounding (over is regrouped: about 1e-7).
#include <algorithm>
#include <chrono>

#include "composite/pieces.h"
#include "composite/strategies.h"
#include "render/warp.h"

namespace sw {

void composite_over_gather(CompositeContext& ctx) {
  Communicator& comm = *ctx.comm;
  const Partition& part = *ctx.partition;
  const IntermediateImage& mine = *ctx.partial;
  CompositeBuffers& b = ctx.buffers;
  const int me = comm.rank(), P = comm.size();
  auto t0 = std::chrono::steady_clock::now();
  const Rect own = nonzero_rect(mine, window_rect(mine));  // what this rank contributes
  b.send.clear();
  if (me != 0 && !own.empty()) append_piece(b.send, mine, own);
  if (P > 1) comm.gatherv(b.send.data(), b.send.size(), 0, b.recv, b.counts);
  if (me != 0) {
    ctx.composite_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    return;
  }

  // Rank 0: the ranks in depth order (front first) and where their pieces start.
  std::vector<int>& order = b.ranks;
  order.resize(P);
  for (int r = 0; r < P; ++r) order[r] = r;
  std::sort(order.begin(), order.end(), [&](int x, int y) {
    const int ox = part.modules[x].front_to_back_order, oy = part.modules[y].front_to_back_order;
    return ox != oy ? ox < oy : x < y;  // ties by rank: a total order, no scratch allocation
  });
  b.offsets.assign(P + 1, 0);
  for (int r = 0; r < P; ++r) b.offsets[r + 1] = b.offsets[r] + (P > 1 ? b.counts[r] : 0);
  // Pieces of rank r: its own partial for rank 0, else the packed block.
  auto each_piece = [&](int r, auto&& fn) {
    if (r == 0) {
      if (!own.empty()) fn(view_of(mine, own));
      return;
    }
    for (size_t at = b.offsets[r]; at < b.offsets[r + 1];) {
      PieceView v;
      at += read_piece(b.recv.data() + at, b.offsets[r + 1] - at, &v);
      fn(v);
    }
  };
  Rect all;  // union of the pieces
  for (int r = 0; r < P; ++r) each_piece(r, [&](const PieceView& v) { all = unite(all, v.rect); });
  clear_window(b.inter, all, mine.channels);
  const Blend behind = depth_blend(ctx, Blend::under);
  for (int r : order) each_piece(r, [&](const PieceView& v) { blend_piece(b.inter, v, behind, b.row); });
  auto t1 = std::chrono::steady_clock::now();
  ctx.composite_ms += std::chrono::duration<double, std::milli>(t1 - t0).count();

  clear_final(ctx.image, ctx.width, ctx.height);
  if (!all.empty()) warp_intermediate(warp_source(ctx, b.inter), *ctx.f, WarpOwnership{}, ctx.image);
  ctx.warp_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t1).count();
}

}  // namespace sw
