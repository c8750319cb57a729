// column_over_merge.cpp: 2-D partitioning (Lin-Yang-Chung sec. 4.2): `over` down each grid column, then merge.
//
// Grid column j (strip j) holds Pv slabs. Every non-empty slab sends the
// bounding box of its non-zero intermediate pixels to the column's owner (the
// module with owns_final; an all-transparent slab sends an empty message, an
// empty module nothing), which composites them front to back in
// front_to_back_order,
//     I <- I + (1 - I_alpha) P_i,
// over the union of the slabs' windows. The paper warps each slab first and
// composites the warped images; warping does not commute with `over`, so the
// owner composites the intermediate images and warps once, with ownership of
// its strip's final pixels. The strips then merge at rank 0 (merge_final_pixels).
// A column with one non-empty slab (Pv = 1) warps its own partial image: the
// result is then the serial renderer's bit for bit.
#include <algorithm>
#include <chrono>

#include "composite/pieces.h"
#include "composite/strategies.h"

namespace sw {

namespace {
constexpr int kTagColumn = 3;  // slab -> column owner
}  // namespace

void composite_column_over_merge(CompositeContext& ctx) {
  Communicator& comm = *ctx.comm;
  const Partition& part = *ctx.partition;
  const IntermediateImage& mine = *ctx.partial;
  CompositeBuffers& b = ctx.buffers;
  const int me = comm.rank();
  const Module& m = part.modules[me];

  // The column's owner and its other non-empty slabs.
  const auto [owner, others] = column_roles(part, m);

  const IntermediateImage* src = nullptr;  // what this rank warps (the owner only)
  if (owner >= 0 && me != owner && !m.empty) {
    auto t0 = std::chrono::steady_clock::now();
    const Rect own = nonzero_rect(mine, window_rect(mine));
    b.send.clear();
    if (!own.empty()) append_piece(b.send, mine, own);
    comm.send(b.send.data(), b.send.size(), owner, kTagColumn);
    ctx.composite_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  } else if (me == owner && others == 0) {
    src = &mine;  // a single slab: its own image, untouched
  } else if (me == owner) {
    auto t0 = std::chrono::steady_clock::now();
    std::vector<int>& slabs = b.ranks;  // non-empty modules of the column, front first
    slabs.clear();
    Rect all;  // union of their windows
    for (const Module& x : part.modules)
      if (x.col == m.col && (!x.empty || x.rank == me)) {
        slabs.push_back(x.rank);
        all = unite(all, Rect{x.region_u.lo, x.region_v.lo, x.region_u.hi, x.region_v.hi});
      }
    std::sort(slabs.begin(), slabs.end(), [&](int x, int y) {
      const int ox = part.modules[x].front_to_back_order, oy = part.modules[y].front_to_back_order;
      return ox != oy ? ox < oy : x < y;  // ties by rank
    });
    clear_window(b.inter, all, mine.channels);
    for (int x : slabs) {
      if (x == me) {
        blend_piece(b.inter, view_of(mine, nonzero_rect(mine, window_rect(mine))), depth_blend(ctx, Blend::under), b.row);
        continue;
      }
      comm.recv(b.recv, x, kTagColumn);
      size_t at = 0;  // read position
      while (at < b.recv.size()) {
        PieceView v;
        at += read_piece(b.recv.data() + at, b.recv.size() - at, &v);
        blend_piece(b.inter, v, depth_blend(ctx, Blend::under), b.row);
      }
    }
    src = &b.inter;
    ctx.composite_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  merge_final_pixels(ctx, src, module_ownership(part, m));
}

}  // namespace sw
