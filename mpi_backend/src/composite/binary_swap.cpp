// binary_swap.cpp: binary-swap compositing (Ma et al. 1994) of full-size intermediate images, any P.
//
// Ranks are put in depth order d = 0..K-1 (front_to_back_order). The paper
// (Lin-Yang-Chung sec. 2) names the power-of-two restriction of slice
// partitioning as a drawback; it is removed by folding first: with P' the
// largest power of two <= K and e = K - P', depth neighbours (2i, 2i+1),
// i < e, fold into 2i (the back one sends its image, the front one puts it
// under its own), so the P' survivors each hold a contiguous depth range and
// stay in depth order. Round b = 1, 2, 4, .. < P' then pairs survivor q with
// q ^ b: the lower index keeps the first half of the current rows, the other
// the second half; each sends the half it gives away and composites the half it
// keeps, the partner's piece in front when the partner's index is lower:
//     I <- P + (1 - P_alpha) I   (partner in front),  I <- I + (1 - I_alpha) P  (behind).
// Survivor q's image is then rows [r0, r1) of the complete intermediate image;
// rank 0 gathers the pieces and warps once.
//
// Only the non-empty modules take part (K of them, folded to a power of two
// the same way); empty modules send nothing. Every message is cropped to the
// bounding box of what the sender may hold non-zero in the rows it sends
// (tracked as a rectangle), so transparent regions cost an empty message only.
#include <algorithm>
#include <chrono>
#include <cstring>

#include "composite/pieces.h"
#include "composite/strategies.h"
#include "render/warp.h"

namespace sw {

namespace {

constexpr int kTagFold = 1;   // back rank of a folded pair -> front rank
constexpr int kTagSwap = 2;   // + round index

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// Blends every piece found in bytes [p, p+n) into img.
Rect blend_all(IntermediateImage& img, const std::vector<uint8_t>& bytes, Blend mode, std::vector<float>& row) {
  Rect got;  // union of the received pieces
  size_t at = 0;
  while (at < bytes.size()) {
    PieceView v;
    at += read_piece(bytes.data() + at, bytes.size() - at, &v);
    blend_piece(img, v, mode, row);
    got = unite(got, v.rect);
  }
  return got;
}

}  // namespace

void composite_binary_swap(CompositeContext& ctx) {
  Communicator& comm = *ctx.comm;
  const Partition& part = *ctx.partition;
  const IntermediateImage& mine = *ctx.partial;
  CompositeBuffers& b = ctx.buffers;
  const int me = comm.rank(), P = comm.size();
  const int C = mine.channels;
  const Rect full{0, 0, ctx.f->inter_width, ctx.f->inter_height};
  auto t0 = std::chrono::steady_clock::now();

  // Depth order of the ranks with work: order[d] = rank at depth d (front first).
  // Empty modules hold nothing and take no part (they send nothing).
  std::vector<int>& order = b.ranks;
  order.clear();
  for (const Module& x : part.modules)
    if (!x.empty) order.push_back(x.rank);
  std::sort(order.begin(), order.end(), [&](int x, int y) {
    const int ox = part.modules[x].front_to_back_order, oy = part.modules[y].front_to_back_order;
    return ox != oy ? ox < oy : x < y;  // ties by rank: a total order, no scratch allocation
  });
  const int K = int(order.size());  // ranks taking part
  const int d = int(std::find(order.begin(), order.end(), me) - order.begin());  // K when not taking part
  int P2 = 1;  // largest power of two <= K
  while (P2 * 2 <= K) P2 *= 2;
  const int extra = K - P2;
  auto survivor = [&](int q) { return q < extra ? order[2 * q] : order[q + extra]; };  // rank of survivor q

  bool active = d < K;  // holds part of the image
  // This rank's full-size image (rank 0 assembles in it too) and the rectangle holding its non-zero pixels.
  IntermediateImage& img = b.inter;
  Rect box;
  if (active || me == 0) {
    clear_window(img, full, C);
    box = nonzero_rect(mine, window_rect(mine));
    blend_piece(img, view_of(mine, box), Blend::copy, b.row);
  }
  if (active && d < 2 * extra) {
    if (d % 2 == 1) {
      // Back rank of a pair: hand everything to the front rank.
      b.send.clear();
      if (!box.empty()) append_piece(b.send, img, box);
      comm.send(b.send.data(), b.send.size(), order[d - 1], kTagFold);
      active = false;
    } else {
      comm.recv(b.recv, order[d + 1], kTagFold);
      box = unite(box, blend_all(img, b.recv, depth_blend(ctx, Blend::under), b.row));
    }
  }
  int r0 = 0, r1 = full.y1;  // rows this rank is responsible for
  if (active) {
    const int q = d < 2 * extra ? d / 2 : d - extra;  // survivor index, in depth order
    int round = 0;
    for (int bit = 1; bit < P2; bit <<= 1, ++round) {
      const int partner = q ^ bit;
      const int mid = r0 + (r1 - r0) / 2;
      const bool keep_first = (q & bit) == 0;  // the lower index keeps rows [r0, mid), the other [mid, r1)
      const Rect keep{full.x0, keep_first ? r0 : mid, full.x1, keep_first ? mid : r1};
      const Rect give{full.x0, keep_first ? mid : r0, full.x1, keep_first ? r1 : mid};
      b.send.clear();
      const Rect out = intersect(box, give);
      if (!out.empty()) append_piece(b.send, img, out);
      comm.sendrecv(b.send.data(), b.send.size(), survivor(partner), kTagSwap + round, b.recv, survivor(partner),
                    kTagSwap + round);
      box = intersect(box, keep);
      box = unite(box, blend_all(img, b.recv, depth_blend(ctx, partner < q ? Blend::over : Blend::under), b.row));
      r0 = keep.y0;
      r1 = keep.y1;
    }
  } else {
    r0 = r1 = 0;
  }

  // Gather the finished pieces at rank 0.
  const Rect done = active ? intersect(box, Rect{full.x0, r0, full.x1, r1}) : Rect{};
  b.send.clear();
  if (me != 0 && !done.empty()) append_piece(b.send, img, done);
  if (P > 1) comm.gatherv(b.send.data(), b.send.size(), 0, b.recv, b.counts);
  if (me != 0) {
    ctx.composite_ms += ms_since(t0);
    return;
  }
  // Rank 0: its own rows are in place; rows it gave away hold stale pixels: clear them.
  const size_t row_floats = size_t(img.width) * C;
  for (int y = 0; y < img.height; ++y)
    if (y < r0 || y >= r1) std::memset(img.row(y), 0, row_floats * sizeof(float));
  blend_all(img, b.recv, Blend::copy, b.row);
  auto t1 = std::chrono::steady_clock::now();
  ctx.composite_ms += std::chrono::duration<double, std::milli>(t1 - t0).count();
  clear_final(ctx.image, ctx.width, ctx.height);
  warp_intermediate(warp_source(ctx, img), *ctx.f, WarpOwnership{}, ctx.image);
  ctx.warp_ms += ms_since(t1);
}

}  // namespace sw
