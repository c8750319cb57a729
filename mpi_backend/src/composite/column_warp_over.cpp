// column_warp_over.cpp: the paper's 2-D order (Lin-Yang-Chung sec. 4.2): warp, `over` down each column, merge.
//
// Every rank warps its own partial intermediate image (its module window) into
// final-image space, writing only the final pixels its grid column owns
// (floor(u or v) in [final_lo, final_hi), the column strip), crops the result
// to the bounding box of its non-zero pixels and sends it to the column's owner
// (the module with owns_final: P_{Pv-1,j} in the paper, or the last non-empty
// slab; an all-transparent slab sends an empty message, an empty module
// nothing). The owner composites the column's partial final images front to
// back in front_to_back_order,
//     I <- I + (1 - I_alpha) W(P_i),
// over the union of their final boxes, and the columns merge by one gatherv at
// rank 0 (gather_final_spans). The bilinear warp W does not commute with
// `over` (W(A over B) != W(A) over W(B) where the alphas vary between the four
// samples), so this order is NOT exact: column_over_merge is the exact
// strategy; this one is offered so the paper's error can be measured. A column
// with one non-empty slab (Pv = 1) has no `over` step: it warps its own partial
// image exactly as merge_final_pixels does, bit for bit the serial renderer's.
#include <algorithm>
#include <chrono>

#include "composite/pieces.h"
#include "composite/strategies.h"

namespace sw {

namespace {
constexpr int kTagColumnFinal = 4;  // slab's warped pixels -> column owner
}  // namespace

void composite_column_warp_over(CompositeContext& ctx) {
  // The columns' merge mixes ranks that warp their own pixels with owners that send a
  // column composited in float: one gather, one format, so the 8-bit finish is off here.
  ctx.want_rgba8 = false;
  Communicator& comm = *ctx.comm;
  const Partition& part = *ctx.partition;
  const IntermediateImage& mine = *ctx.partial;
  CompositeBuffers& b = ctx.buffers;
  const int me = comm.rank();
  const Module& m = part.modules[me];

  // The column's owner and its other non-empty slabs.
  const auto [owner, others] = column_roles(part, m);
  if (owner >= 0 && me == owner && others == 0) {
    merge_final_pixels(ctx, &mine, module_ownership(part, m));  // one slab: no `over`, exact
    return;
  }
  if (me == 0) clear_final(ctx.image, ctx.width, ctx.height);
  b.send.clear();  // this rank's pieces for the merge
  if (owner < 0) {
    // A column without final pixels (nothing visible in it): nothing to send.
  } else if (me != owner) {
    if (!m.empty) {
      const WarpOwnership own = module_ownership(part, part.modules[owner]);
      warp_owned_pixels(ctx, mine, own, [&](const Image& pf, Rect nz) { append_piece(b.send, pf, nz); });
      auto t0 = std::chrono::steady_clock::now();
      comm.send(b.send.data(), b.send.size(), owner, kTagColumnFinal);
      b.send.clear();  // the owner merges the column
      ctx.composite_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    }
  } else {
    const WarpOwnership own = module_ownership(part, m);
    std::vector<int>& slabs = b.ranks;  // non-empty modules of the column (and the owner), front first
    slabs.clear();
    Rect all;  // union of the final boxes their warps can write
    for (const Module& x : part.modules)
      if (x.col == m.col && (!x.empty || x.rank == me)) {
        slabs.push_back(x.rank);
        all = unite(all, final_rect(*ctx.f, Rect{x.region_u.lo, x.region_v.lo, x.region_u.hi, x.region_v.hi},
                                    ctx.width, ctx.height));
      }
    all = unite(all, final_rect(*ctx.f, mine, ctx.width, ctx.height));  // the owner's own window, in any case
    std::sort(slabs.begin(), slabs.end(), [&](int x, int y) {
      const int ox = part.modules[x].front_to_back_order, oy = part.modules[y].front_to_back_order;
      return ox != oy ? ox < oy : x < y;  // ties by rank
    });
    clear_window(b.inter, all, 4);  // RGBA, in final-image pixels
    for (int x : slabs) {
      if (x == me) {
        // Its own warped pixels (this `over` is timed with the warp).
        warp_owned_pixels(ctx, mine, own, [&](const Image& pf, Rect nz) {
          blend_piece(b.inter, view_of(pf, nz), Blend::under, b.row);
        });
        continue;
      }
      auto t0 = std::chrono::steady_clock::now();
      comm.recv(b.recv, x, kTagColumnFinal);
      size_t at = 0;  // read position
      while (at < b.recv.size()) {
        PieceView v;
        at += read_piece(b.recv.data() + at, b.recv.size() - at, &v);
        blend_piece(b.inter, v, Blend::under, b.row);
      }
      ctx.composite_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    }
    // The column's partial final image joins the merge.
    auto t0 = std::chrono::steady_clock::now();
    const Rect nz = nonzero_rect(b.inter, window_rect(b.inter));
    if (me == 0)
      add_piece(ctx.image, view_of(b.inter, nz), b.row);  // lands on zeros: exact
    else if (!nz.empty())
      append_spans(b.send, b.inter, nz);
    ctx.composite_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  gather_final_spans(ctx);
}

}  // namespace sw
