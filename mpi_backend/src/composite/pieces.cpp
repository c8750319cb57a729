// pieces.cpp: packing, `over` and the merge of owned final pixels.
#include "composite/pieces.h"

#include <algorithm>
#include <chrono>
#include <climits>
#include <cmath>
#include <cstring>
#include <stdexcept>

#include "render/frame_buffers.h"

namespace sw {

namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// Bounding box of non-zero pixels in rows [r.y0, r.y1), columns [r.x0, r.x1) of a
// row-major float image; pixel (x, y) at base + (y - oy) * stride + (x - ox) * C.
Rect nonzero_in(const float* base, int ox, int oy, size_t stride, int C, Rect r) {
  Rect box{INT_MAX, INT_MAX, INT_MIN, INT_MIN};
  for (int y = r.y0; y < r.y1; ++y) {
    const float* row = base + size_t(y - oy) * stride;
    int first = -1, last = -1;  // first and last non-zero pixel of the row
    for (int x = r.x0; x < r.x1; ++x) {
      const float* p = row + size_t(x - ox) * C;
      bool nz = false;
      for (int c = 0; c < C; ++c) nz = nz || p[c] != 0.0f;
      if (nz) {
        if (first < 0) first = x;
        last = x;
      }
    }
    if (first < 0) continue;
    box.x0 = std::min(box.x0, first);
    box.x1 = std::max(box.x1, last + 1);
    box.y0 = std::min(box.y0, y);
    box.y1 = std::max(box.y1, y + 1);
  }
  return box.empty() ? Rect{} : box;
}

void append_rows(std::vector<uint8_t>& out, const float* base, int ox, int oy, size_t stride, int C, Rect r) {
  PieceHeader h{r.x0, r.y0, r.width(), r.height(), C, 0};
  const size_t row_bytes = size_t(r.width()) * C * sizeof(float);
  const size_t at = out.size();
  out.resize(at + sizeof(h) + row_bytes * r.height());
  std::memcpy(out.data() + at, &h, sizeof(h));
  uint8_t* dst = out.data() + at + sizeof(h);
  for (int y = r.y0; y < r.y1; ++y, dst += row_bytes)
    std::memcpy(dst, base + size_t(y - oy) * stride + size_t(r.x0 - ox) * C, row_bytes);
}

// Row y of a piece as floats (copied: packed bytes carry no float objects).
const float* piece_row(const PieceView& p, int y, std::vector<float>& row) {
  const size_t n = size_t(p.rect.width()) * p.channels;
  if (row.size() < n) row.resize(n);
  std::memcpy(row.data(), p.bytes + size_t(y - p.rect.y0) * p.row_stride, n * sizeof(float));
  return row.data();
}

template <int C>
void blend_rows(IntermediateImage& acc, const PieceView& p, Blend mode, std::vector<float>& scratch) {
  for (int y = p.rect.y0; y < p.rect.y1; ++y) {
    const float* s = piece_row(p, y, scratch);
    float* d = acc.row(y - acc.v0) + size_t(p.rect.x0 - acc.u0) * C;
    const int w = p.rect.width();
    if (mode == Blend::copy) {
      std::memcpy(d, s, size_t(w) * C * sizeof(float));
      continue;
    }
    if (mode == Blend::max || mode == Blend::add) {
      for (int e = 0; e < w * C; ++e) d[e] = mode == Blend::add ? d[e] + s[e] : std::max(d[e], s[e]);
      continue;
    }
    for (int x = 0; x < w; ++x, s += C, d += C) {
      if (mode == Blend::under) {
        const float t = 1.0f - d[C - 1];  // transparency of what is in front
        for (int c = 0; c < C; ++c) d[c] += t * s[c];
      } else {
        const float t = 1.0f - s[C - 1];
        for (int c = 0; c < C; ++c) d[c] = s[c] + t * d[c];
      }
    }
  }
}

}  // namespace

Rect intersect(Rect a, Rect b) {
  Rect r{std::max(a.x0, b.x0), std::max(a.y0, b.y0), std::min(a.x1, b.x1), std::min(a.y1, b.y1)};
  return r.empty() ? Rect{} : r;
}

Rect unite(Rect a, Rect b) {
  if (a.empty()) return b;
  if (b.empty()) return a;
  return Rect{std::min(a.x0, b.x0), std::min(a.y0, b.y0), std::max(a.x1, b.x1), std::max(a.y1, b.y1)};
}

Rect window_rect(const IntermediateImage& img) {
  Rect r{img.u0, img.v0, img.u0 + img.width, img.v0 + img.height};
  return r.empty() ? Rect{} : r;
}

Rect nonzero_rect(const IntermediateImage& img, Rect within) {
  Rect r = intersect(within, window_rect(img));
  if (r.empty()) return Rect{};
  return nonzero_in(img.pixels.data(), img.u0, img.v0, size_t(img.width) * img.channels, img.channels, r);
}

Rect nonzero_rect(const Image& img, Rect within) {
  Rect r = intersect(within, Rect{0, 0, img.width, img.height});
  if (r.empty()) return Rect{};
  return nonzero_in(img.rgba.data(), 0, 0, size_t(img.width) * 4, 4, r);
}

void append_piece(std::vector<uint8_t>& out, const IntermediateImage& img, Rect r) {
  append_rows(out, img.pixels.data(), img.u0, img.v0, size_t(img.width) * img.channels, img.channels, r);
}

void append_piece(std::vector<uint8_t>& out, const Image& img, Rect r) {
  append_rows(out, img.rgba.data(), 0, 0, size_t(img.width) * 4, 4, r);
}

size_t read_piece(const uint8_t* p, size_t n, PieceView* v) {
  PieceHeader h;
  if (n < sizeof(h)) throw std::runtime_error("composite: truncated piece header");
  std::memcpy(&h, p, sizeof(h));
  if (h.width < 0 || h.height < 0 || (h.channels != 2 && h.channels != 4))
    throw std::runtime_error("composite: malformed piece header");
  const size_t row_bytes = size_t(h.width) * h.channels * sizeof(float);
  const size_t total = sizeof(h) + row_bytes * size_t(h.height);
  if (n < total) throw std::runtime_error("composite: truncated piece");
  v->rect = Rect{h.x0, h.y0, h.x0 + h.width, h.y0 + h.height};
  v->channels = h.channels;
  v->bytes = p + sizeof(h);
  v->row_stride = row_bytes;
  return total;
}

PieceView view_of(const IntermediateImage& img, Rect r) {
  PieceView v;
  v.rect = intersect(r, window_rect(img));
  v.channels = img.channels;
  v.row_stride = size_t(img.width) * img.channels * sizeof(float);
  if (!v.rect.empty())
    v.bytes = reinterpret_cast<const uint8_t*>(img.pixels.data() +
                                               (size_t(v.rect.y0 - img.v0) * img.width + (v.rect.x0 - img.u0)) *
                                                   img.channels);
  return v;
}

PieceView view_of(const Image& img, Rect r) {
  PieceView v;
  v.rect = intersect(r, Rect{0, 0, img.width, img.height});
  v.channels = 4;
  v.row_stride = size_t(img.width) * 4 * sizeof(float);
  if (!v.rect.empty())
    v.bytes = reinterpret_cast<const uint8_t*>(img.rgba.data() + (size_t(v.rect.y0) * img.width + v.rect.x0) * 4);
  return v;
}

void blend_piece(IntermediateImage& acc, const PieceView& p, Blend mode, std::vector<float>& row) {
  if (p.rect.empty()) return;
  if (p.channels != acc.channels) throw std::runtime_error("composite: piece channels differ from the image's");
  Rect inside = intersect(p.rect, window_rect(acc));
  if (inside.x0 != p.rect.x0 || inside.y0 != p.rect.y0 || inside.x1 != p.rect.x1 || inside.y1 != p.rect.y1)
    throw std::runtime_error("composite: piece outside the image window");
  if (acc.channels == 2)
    blend_rows<2>(acc, p, mode, row);
  else
    blend_rows<4>(acc, p, mode, row);
}

void add_piece(Image& out, const PieceView& p, std::vector<float>& row) {
  if (p.rect.empty()) return;
  if (p.channels != 4) throw std::runtime_error("composite: final pieces are RGBA");
  Rect inside = intersect(p.rect, Rect{0, 0, out.width, out.height});
  if (inside.x0 != p.rect.x0 || inside.y0 != p.rect.y0 || inside.x1 != p.rect.x1 || inside.y1 != p.rect.y1)
    throw std::runtime_error("composite: final piece outside the image");
  const int n = p.rect.width() * 4;  // floats per row
  for (int y = p.rect.y0; y < p.rect.y1; ++y) {
    const float* s = piece_row(p, y, row);
    float* d = out.pixel(p.rect.x0, y);
    for (int e = 0; e < n; ++e) d[e] += s[e];  // the owner's value lands on a zero: exact
  }
}

void clear_window(IntermediateImage& img, Rect r, int channels) {
  img.u0 = r.x0;
  img.v0 = r.y0;
  img.width = r.width();
  img.height = r.height();
  img.channels = channels;
  img.pixels.assign(size_t(img.width) * img.height * channels, 0.0f);
}

void clear_final(Image& img, int W, int H) {
  img.width = W;
  img.height = H;
  img.rgba.assign(size_t(W) * H * 4, 0.0f);
}

Rect final_rect(const ViewFactorization& f, const IntermediateImage& inter, int W, int H) {
  return final_rect(f, window_rect(inter), W, H);
}

Rect final_rect(const ViewFactorization& f, Rect window, int W, int H) {
  if (window.empty()) return Rect{};
  // The warp writes (c, r) when floor(u) in [u0-1, u0+w-1] and floor(v) in [v0-1, v0+h-1]
  // for (u, v) = intermediate_from_image(c+0.5, r+0.5): (c+0.5, r+0.5) lies in the image
  // of [u0-1, u0+w] x [v0-1, v0+h]; one pixel of margin absorbs round-off of the inverse.
  const Affine2& a = f.image_from_intermediate;
  const double us[2] = {double(window.x0) - 1, double(window.x1)};
  const double vs[2] = {double(window.y0) - 1, double(window.y1)};
  double xmin = INFINITY, xmax = -INFINITY, ymin = INFINITY, ymax = -INFINITY;
  for (double u : us)
    for (double v : vs) {
      double x, y;
      a.apply(u, v, &x, &y);
      xmin = std::min(xmin, x);
      xmax = std::max(xmax, x);
      ymin = std::min(ymin, y);
      ymax = std::max(ymax, y);
    }
  auto clampi = [](double x, int lo, int hi) { return static_cast<int>(std::clamp(x, double(lo), double(hi))); };
  Rect r{clampi(std::floor(xmin - 0.5) - 1, 0, W), clampi(std::floor(ymin - 0.5) - 1, 0, H),
         clampi(std::floor(xmax - 0.5) + 2, 0, W), clampi(std::floor(ymax - 0.5) + 2, 0, H)};
  return r.empty() ? Rect{} : r;
}

Blend depth_blend(const CompositeContext& ctx, Blend mode) {
  switch (ctx.projection.mode) {
    case BlendMode::composite: return mode;
    case BlendMode::average: return mode == Blend::copy ? mode : Blend::add;
    default: return mode == Blend::copy ? mode : Blend::max;
  }
}

const IntermediateImage& warp_source(CompositeContext& ctx, const IntermediateImage& src) {
  if (!is_projection(ctx.projection.mode)) return src;
  classify_projection(ctx.projection, src, &ctx.buffers.classified);
  return ctx.buffers.classified;
}

WarpOwnership module_ownership(const Partition& p, const Module& m) {
  return WarpOwnership{p.cut_axis == CutAxis::u ? 0 : 1, m.final_lo, m.final_hi};
}

void warp_owned_pixels(CompositeContext& ctx, const IntermediateImage& src, const WarpOwnership& own,
                       const std::function<void(const Image& warped, Rect nonzero)>& use) {
  if (src.width <= 0 || src.height <= 0) return;
  const Rect box = final_rect(*ctx.f, src, ctx.width, ctx.height);
  if (box.empty()) return;
  auto t0 = std::chrono::steady_clock::now();
  Image& pf = ctx.buffers.partial_final;
  if (pf.width != ctx.width || pf.height != ctx.height) pf = Image(ctx.width, ctx.height);
  warp_intermediate(src, *ctx.f, own, pf, box.y0, box.y1);
  const Rect nz = nonzero_rect(pf, box);
  if (!nz.empty()) use(pf, nz);
  for (int y = box.y0; y < box.y1; ++y) std::memset(pf.pixel(box.x0, y), 0, size_t(box.width()) * 4 * sizeof(float));
  ctx.warp_ms += ms_since(t0);
}

void append_spans(std::vector<uint8_t>& out, const IntermediateImage& img, Rect r) {
  r = intersect(r, window_rect(img));
  for (int y = r.y0; y < r.y1; ++y) {
    const WarpSpan s{y, r.x0, r.x1};
    const size_t at = out.size(), bytes = size_t(r.width()) * 4 * sizeof(float);
    out.resize(at + sizeof s + bytes);
    std::memcpy(out.data() + at, &s, sizeof s);
    std::memcpy(out.data() + at + sizeof s, img.row(y - img.v0) + size_t(r.x0 - img.u0) * 4, bytes);
  }
}

namespace {

constexpr int kTagMergeSpans = 5;  // a rank's final-pixel spans (and the caller's carry) -> rank 0

// The merge's transfer: every rank but 0 sends ctx.buffers.send (its spans), then what
// ctx.append_carry appends and that carry's size (8 bytes), to rank 0 in one message (no byte
// at all when there is neither); rank 0 takes the messages in rank order and hands each
// rank's spans to `place`. One message a rank and no collective: rank 0 waits only for the
// messages, never for a rank to answer it (the gatherv's count exchange before its data
// made each wait for the other to run), and the frame's figures ride along (engine.cpp).
template <class Place>
void send_spans_to_root(CompositeContext& ctx, Place&& place) {
  Communicator& comm = *ctx.comm;
  CompositeBuffers& b = ctx.buffers;
  const int P = comm.size(), me = comm.rank();
  if (P == 1) return;
  const bool carry = static_cast<bool>(ctx.append_carry);
  if (me != 0) {
    if (carry) {
      const size_t at = b.send.size();
      ctx.append_carry(ctx, b.send);
      const uint64_t n = b.send.size() - at;
      b.send.resize(b.send.size() + sizeof n);
      std::memcpy(b.send.data() + b.send.size() - sizeof n, &n, sizeof n);
    }
    comm.send(b.send.data(), b.send.size(), 0, kTagMergeSpans);
    ctx.carry_delivered = carry;
    return;
  }
  ctx.carried.resize(P);
  for (int q = 1; q < P; ++q) {
    comm.recv(b.recv, q, kTagMergeSpans);
    size_t spans = b.recv.size();
    ctx.carried[q].clear();
    if (carry) {
      uint64_t n = 0;
      if (spans < sizeof n) throw std::runtime_error("composite: a merge message without its carry");
      std::memcpy(&n, b.recv.data() + spans - sizeof n, sizeof n);
      if (n > spans - sizeof n) throw std::runtime_error("composite: malformed merge carry");
      spans -= sizeof n + n;
      ctx.carried[q].assign(b.recv.begin() + spans, b.recv.begin() + spans + n);
    }
    place(b.recv.data(), spans);
  }
  ctx.carry_delivered = carry;
}

// Rank 0, 8-bit merge: every final pixel its background value, its own pixels warped
// straight in, then the other ranks' spans copied in: each pixel has one owner, and a
// pixel no span covers is transparent, which converts to exactly that background value.
// This copies one stream of 8-bit spans (WarpSpan + straight RGBA8) into the frame.
void copy_rgba8_spans(CompositeContext& ctx, const uint8_t* stream, size_t size) {
  size_t at = 0;
  while (at < size) {
    WarpSpan s;
    if (size - at < sizeof s) throw std::runtime_error("composite: truncated span header");
    std::memcpy(&s, stream + at, sizeof s);
    at += sizeof s;
    const size_t bytes = size_t(s.c1 - s.c0) * 4;
    if (s.row < 0 || s.row >= ctx.height || s.c0 < 0 || s.c1 > ctx.width || s.c1 < s.c0 || size - at < bytes)
      throw std::runtime_error("composite: malformed span");
    std::memcpy(ctx.rgba8.data() + (size_t(s.row) * ctx.width + s.c0) * 4, stream + at, bytes);
    at += bytes;
  }
}

// Rank 0, before its warp: the frame (the buffer the last reply gave back), every pixel
// the background's value; its own pixels are then warped straight into it.
void start_rgba8_frame(CompositeContext& ctx) {
  uint8_t fill[4];
  const float zero[4] = {0, 0, 0, 0};
  rgba8_from_pixels(zero, 1, ctx.background, fill);
  const size_t bytes = size_t(ctx.width) * ctx.height * 4;
  if (ctx.rgba8.size() != bytes) ctx.rgba8 = take_frame_buffer(bytes);  // the last one left with its reply
  // One pixel, then the filled part copied after itself (a memcpy of 4, 8, 16, ... bytes):
  // the per-pixel loop of 4-byte copies was not vectorized (0.9% of swpool's samples, a
  // fifth of the warp's, in a perf of the 512 static rows).
  uint8_t* px = ctx.rgba8.data();
  if (fill[0] == fill[1] && fill[1] == fill[2] && fill[2] == fill[3]) {  // no background (zeros), or white:
    std::memset(px, fill[0], bytes);                                     // writes only (1 MiB: 18 against 26 us)
    return;
  }
  if (bytes) std::memcpy(px, fill, 4);
  for (size_t done = 4; done < bytes; done *= 2) std::memcpy(px + done, px, std::min(done, bytes - done));
}

}  // namespace

void merge_final_pixels(CompositeContext& ctx, const IntermediateImage* src, const WarpOwnership& own) {
  const int me = ctx.comm->rank();
  CompositeBuffers& b = ctx.buffers;
  // The partial image's content, while it is the image warped (a projection warps its colours).
  const RowSpans* content = src == ctx.partial && ctx.partial_content &&
                                    ctx.partial_content->lo.size() == size_t(std::max(src->height, 0))
                                ? ctx.partial_content : nullptr;
  if (src && src->width > 0 && src->height > 0) src = &warp_source(ctx, *src);
  if (src != ctx.partial) content = nullptr;
  b.send.clear();
  if (ctx.want_rgba8) {
    // Every rank warps its pixels and converts them to 8 bits itself, row by row (no
    // float stream in between): rank 0 straight into the frame, the others into spans
    // for the gather. Rank 0 neither clears a float image nor converts the whole
    // frame, and a quarter of the bytes travel.
    if (me == 0) {
      auto t0 = std::chrono::steady_clock::now();
      start_rgba8_frame(ctx);
      ctx.composite_ms += ms_since(t0);
    }
    if (src && src->width > 0 && src->height > 0) {
      const Rect box = final_rect(*ctx.f, *src, ctx.width, ctx.height);
      if (!box.empty()) {
        auto t0 = std::chrono::steady_clock::now();
        if (me == 0)
          warp_owned_rgba8(*src, *ctx.f, own, ctx.width, ctx.height, box.y0, box.y1, ctx.background, ctx.rgba8.data(),
                           content);
        else
          warp_owned_rgba8_spans(*src, *ctx.f, own, ctx.width, ctx.height, box.y0, box.y1, ctx.background, &b.send,
                                 content);
        ctx.warp_ms += ms_since(t0);
      }
    }
    auto t0 = std::chrono::steady_clock::now();
    send_spans_to_root(ctx, [&](const uint8_t* spans, size_t n) { copy_rgba8_spans(ctx, spans, n); });
    if (me == 0) ctx.rgba8_ready = true;
    ctx.composite_ms += ms_since(t0);
    return;
  }
  if (me == 0) clear_final(ctx.image, ctx.width, ctx.height);
  if (src && src->width > 0 && src->height > 0) {
    if (me == 0) {
      // Rank 0's own pixels go straight into the (zero) final image.
      const Rect box = final_rect(*ctx.f, *src, ctx.width, ctx.height);
      if (!box.empty()) {
        auto t0 = std::chrono::steady_clock::now();
        warp_intermediate(*src, *ctx.f, own, ctx.image, box.y0, box.y1, content);
        ctx.warp_ms += ms_since(t0);
      }
    } else {
      // Straight into the send buffer, row span by row span: no full-size image
      // to scan for its non-zero box and to clear again.
      const Rect box = final_rect(*ctx.f, *src, ctx.width, ctx.height);
      if (!box.empty()) {
        auto t0 = std::chrono::steady_clock::now();
        warp_owned_spans(*src, *ctx.f, own, ctx.width, ctx.height, box.y0, box.y1, &b.send, content);
        ctx.warp_ms += ms_since(t0);
      }
    }
  }
  gather_final_spans(ctx);
}

void gather_final_spans(CompositeContext& ctx) {
  Communicator& comm = *ctx.comm;
  if (comm.size() == 1) return;
  auto t0 = std::chrono::steady_clock::now();
  send_spans_to_root(ctx, [&](const uint8_t* stream, size_t size) {
    size_t at = 0;  // read position in the stream
    while (at < size) {
      WarpSpan s;
      if (size - at < sizeof s) throw std::runtime_error("composite: truncated span header");
      std::memcpy(&s, stream + at, sizeof s);
      at += sizeof s;
      const size_t bytes = size_t(s.c1 - s.c0) * 4 * sizeof(float);
      if (s.row < 0 || s.row >= ctx.height || s.c0 < 0 || s.c1 > ctx.width || s.c1 < s.c0 || size - at < bytes)
        throw std::runtime_error("composite: malformed span");
      // Each final pixel has one owner, so one of the two terms is zero: the sum is exact.
      // (A span may carry zeros over pixels another rank owns: a copy would erase those.)
      float* dst = ctx.image.pixel(s.c0, s.row);
      const float* src = reinterpret_cast<const float*>(stream + at);
      for (size_t n = 0; n < size_t(s.c1 - s.c0) * 4; ++n) dst[n] += src[n];
      at += bytes;
    }
  });
  if (comm.rank() == 0) ctx.composite_ms += ms_since(t0);
}

ColumnRoles column_roles(const Partition& p, const Module& m) {
  ColumnRoles c;
  for (const Module& x : p.modules)
    if (x.col == m.col && x.owns_final) c.owner = x.rank;
  for (const Module& x : p.modules)
    if (x.col == m.col && !x.empty && x.rank != c.owner) ++c.others;
  return c;
}

}  // namespace sw
