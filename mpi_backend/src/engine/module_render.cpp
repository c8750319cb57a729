// module_render.cpp: encoding a rank's module (cached) and compositing its slices into its partial image.
#include "engine/module_render.h"

#include <algorithm>
#include <chrono>
#include <climits>
#include <cmath>
#include <stdexcept>
#include <string>
#include <type_traits>

#include "render/slice_compositing.h"

namespace sw {

namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

bool contains_range(Range outer, Range inner) { return inner.empty() || (outer.lo <= inner.lo && inner.hi <= outer.hi); }

// Channels of a partial image: a projection's two floats, else grey or colour.
int module_channels(const ClassificationTable& table, const ModuleRenderOptions& o) {
  return is_projection(o.blend) || table.grey ? 2 : 4;
}

// Marked opaque: what the serial loop's open bits encode (render/slice_compositing.cpp).
inline bool opaque(float alpha, float ert) { return alpha > 0.0f && alpha >= ert; }

// Rebuilds the opaque-pixel marks of one row from its alphas.
void rebuild_links(IntermediateImage& img, int v_local, float ert) {
  const int C = img.channels;
  const float* px = img.row(v_local);
  for (int x = 0; x < img.width; ++x) img.set_open(v_local, x, !opaque(px[size_t(x) * C + C - 1], ert));
}

// Visits the pixels (local x, local y) of `cut` x `other` (global ranges along the
// cut axis and across it) in a fixed order.
template <class Fn>
void for_pixels(const IntermediateImage& img, bool cut_u, Range cut, Range other, Fn&& fn) {
  for (int c = cut.lo; c < cut.hi; ++c)
    for (int o = other.lo; o < other.hi; ++o) fn(cut_u ? c - img.u0 : o - img.u0, cut_u ? o - img.v0 : c - img.v0);
}

// Module m's window in `out` (C channels), all zero. With `written` (what the previous call left in it,
// render_module_from), only there is it cleared, and `written` becomes what this call's composite will
// grow: nothing yet, or every pixel in a projection mode (its composite does not track what it writes).
void reset_window(IntermediateImage& out, const Module& m, int C, BlendMode blend, RowSpans* written) {
  if (!written) {
    out.reset(m.region_u.lo, m.region_v.lo, m.region_u.size(), m.region_v.size(), C);
    return;
  }
  out.reset_zero_outside(m.region_u.lo, m.region_v.lo, m.region_u.size(), m.region_v.size(), C, *written);
  if (is_projection(blend)) written->all(out.height, out.width);
  else written->none(out.height);
}

// The spans a composite grows in CompositeStats::written: `written` unless a projection fills them whole.
RowSpans* grown_spans(RowSpans* written, BlendMode blend) { return is_projection(blend) ? nullptr : written; }

}  // namespace

void ModuleRenderer::invalidate() {
  key_ = Key{};
  rle_ = std::monostate{};
  pending_key_ = Key{};
  pending_ = std::monostate{};
  pending_end_ = 0;
}

size_t ModuleRenderer::rle_bytes() const {
  size_t n = 0;
  for (const auto* e : {&rle_, &pending_}) {  // the encoding under construction too
    if (auto* a = std::get_if<RleVolume<VoxelUnshaded>>(e)) n += a->bytes();
    if (auto* b = std::get_if<RleVolume<VoxelShaded>>(e)) n += b->bytes();
  }
  return n;
}

// Whether `key` was encoded for this axis, cut, classification and options (its lines may differ).
bool ModuleRenderer::same_options(const Key& key, const ViewFactorization& f, const Partition& part,
                                  uint64_t table_version, const ModuleRenderOptions& o) {
  return key.axis_k == f.axis_k && key.cut == part.cut_axis && key.table_version == table_version &&
         key.min_opacity == o.min_opacity && key.shaded == o.shading && key.blend == o.blend;
}

// Whether `key` holds module m's slices below k_end (all of them: k_end = m.slices.hi).
bool ModuleRenderer::covers(const Key& key, const ViewFactorization& f, const Partition& part, const Module& m,
                            uint64_t table_version, const ModuleRenderOptions& o, int k_end) {
  if (!same_options(key, f, part, table_version, o)) return false;
  if (!contains_range(key.slices, m.slices)) return false;
  for (int k = m.slices.lo; k < std::min(k_end, m.slices.hi); ++k)
    if (!contains_range(key.lines[k - key.slices.lo], m.needed_at(k))) return false;
  return true;
}

// The key of an encoding of module m (its lines per slice empty, to be filled).
ModuleRenderer::Key ModuleRenderer::key_for(const ViewFactorization& f, const Partition& part, const Module& m,
                                            uint64_t table_version, const ModuleRenderOptions& o) {
  Key key;
  key.axis_k = f.axis_k;
  key.cut = part.cut_axis;
  key.slices = m.slices;
  key.table_version = table_version;
  key.min_opacity = o.min_opacity;
  key.shaded = o.shading;
  key.blend = o.blend;
  key.lines.assign(m.slices.size(), Range{});
  return key;
}

void ModuleRenderer::check_inputs(const ViewFactorization& f, const Partition& part, int rank,
                                  const ModuleVoxels& voxels, const ModuleRenderOptions& options) {
  if (rank < 0 || rank >= part.ranks())
    throw std::invalid_argument("render_module: rank " + std::to_string(rank) + " outside the partition's " +
                                std::to_string(part.ranks()) + " modules");
  if (voxels.dims[f.axis_i] != f.ni || voxels.dims[f.axis_j] != f.nj || voxels.dims[f.axis_k] != f.nk)
    throw std::invalid_argument("render_module: voxel dims do not match the view factorization");
  if (!voxels.line_source && !voxels.classes) throw std::invalid_argument("render_module: no voxels given");
  if (options.shading && !voxels.line_source && !voxels.normals)
    throw std::invalid_argument("render_module: shading needs normals");
}

namespace {

// Module m's needs in slice k with the halo margin either side, within the slice's n_cut lines.
Range halo_lines(const Module& m, int k, int n_cut, int halo) {
  const Range need = m.needed_at(k);
  return need.empty() ? Range{} : intersect(Range{need.lo - halo, need.hi + halo}, Range{0, n_cut});
}

// The lines a new encoding of module m keeps in slice k: halo_lines, never a line the source does not hold.
Range fresh_lines(const Module& m, int k, int n_cut, int halo, const ModuleVoxels& voxels) {
  Range r = halo_lines(m, k, n_cut, halo);
  if (voxels.stored_lines && !r.empty()) r = intersect(r, voxels.stored_lines(k));
  return r;
}

// The encoder's input for slices [k0, k1) of a module whose lines per slice are lines[k - first]
// (cut u: i ranges of every line j; cut v: the lines j kept, within [j_span.lo, j_span.hi)).
EncodeInput module_input(const ViewFactorization& f, const Partition& part, const ModuleVoxels& voxels,
                         const ClassificationTable& table, const VoxelVisibility& visible, int k0, int k1,
                         const std::vector<Range>* lines, int first, Range j_span) {
  EncodeInput in;
  in.classes = voxels.classes;
  in.normals = voxels.normals;
  in.dims = voxels.dims;
  in.alpha = &visible.alpha;
  in.min_opacity = visible.min_opacity;
  in.keep_footprint = visible.keep_footprint;
  in.axis_k = f.axis_k;
  in.k_begin = k0;
  in.k_end = k1;
  in.line_source = voxels.line_source;
  in.region = &table.region;
  if (part.cut_axis == CutAxis::u) {
    // Lines are i: keep [lo, hi) of every line j of slice k.
    in.j_begin = 0;
    in.j_end = f.nj;
    in.line_range = [lines, first](int, int k, int* a, int* b) {
      const Range r = (*lines)[k - first];
      *a = r.empty() ? 0 : r.lo;
      *b = r.empty() ? 0 : r.hi;
    };
  } else {
    // Lines are j: keep whole lines j in [lo, hi) of slice k.
    in.j_begin = j_span.empty() ? 0 : j_span.lo;
    in.j_end = j_span.empty() ? 0 : j_span.hi;
    in.line_range = [lines, first](int j, int k, int* a, int* b) {
      if (!(*lines)[k - first].contains(j)) *a = *b = 0;
    };
  }
  return in;
}

}  // namespace

void ModuleRenderer::encode(const ViewFactorization& f, const Partition& part, const Module& m,
                            const ModuleVoxels& voxels, const ClassificationTable& table, uint64_t table_version,
                            const ModuleRenderOptions& o) {
  const bool cut_u = part.cut_axis == CutAxis::u;
  const int n_cut = cut_u ? f.ni : f.nj;  // voxel lines per slice along the cut axis
  Key key = key_for(f, part, m, table_version, o);
  const VoxelVisibility visible = blend_visibility(o.blend, table, o.min_opacity);
  // Lines the cached encoding holds identically (same axis, cut, classification and
  // line range) are copied from it: after a repartition only the lines that entered
  // the module are read and encoded. Not with keep_footprint: a line's runs then
  // depend on its neighbour lines, which a module's storage may have gained since.
  const bool comparable = same_options(key_, f, part, table_version, o) && !visible.keep_footprint;
  // A store's encoding (distributed) also keeps the cached slices beside the module's that the module no
  // longer takes, while the store holds their lines: a view that takes them again then finds them encoded.
  // Dropped with the module's slices, a 10-degree orbit's axis switch at P = 2 encoded 7-14 ms on every
  // pass though its store held every line it needed.
  if (comparable && voxels.stored_lines && !key_.slices.empty()) {
    key.slices = Range{std::min(m.slices.lo, key_.slices.lo), std::max(m.slices.hi, key_.slices.hi)};
    key.lines.assign(key.slices.size(), Range{});
  }
  Range j_span{INT_MAX, INT_MIN};  // lines j stored (cut v)
  for (int k = key.slices.lo; k < key.slices.hi; ++k) {
    const bool cached = comparable && key_.slices.contains(k);
    const Range was = cached ? key_.lines[k - key_.slices.lo] : Range{};
    const Range held = voxels.stored_lines ? intersect(voxels.stored_lines(k), Range{0, n_cut}) : Range{};
    Range r;
    if (!m.slices.contains(k)) {
      if (contains_range(held, was)) r = was;  // outside the module: kept while stored, else dropped
    } else if (cached && contains_range(was, m.needed_at(k)) && (!voxels.stored_lines || contains_range(held, was))) {
      // The cached lines still hold its needs, and the source still holds them: kept, runs copied below.
      // A line the source no longer holds cannot be copied (the encoder reads each line's extent from the
      // source first): kept in the key, it became an empty line that a later view needing it rendered as
      // empty (a distributed store whose slice shrank at a repartition; a 10-degree orbit at P = 2 turning
      // back to an axis gave wrong pixels for four frames, until the slice was encoded again).
      r = was;
    } else if (voxels.stored_lines && comparable) {
      // A slice that left its cached lines, or that the cached encoding did not have, takes every line the
      // source stores: it then lasts as long as the store (a distributed store's slices keep their lines
      // while they hold the module's needs, and grow while the memory limit has room). With the halo margin
      // alone, CThead 256's slices left it every 3 degrees of an orbit at P = 2, each time an encoding
      // (1.3-1.8 ms) with no voxel moved. Not for a whole new encoding (a new transfer function): the stored
      // lines are up to twice the needed ones, and a TF editor's frames encoded 13 ms more at P = 2.
      r = held;
    } else {
      r = fresh_lines(m, k, n_cut, o.halo_margin, voxels);
    }
    key.lines[k - key.slices.lo] = r;
    if (!r.empty()) j_span = Range{std::min(j_span.lo, r.lo), std::max(j_span.hi, r.hi)};
  }
  const EncodeInput in = module_input(f, part, voxels, table, visible, key.slices.lo, key.slices.hi, &key.lines,
                                      key.slices.lo, j_span);
  const Key& old = key_;
  auto same = [&old, &key, cut_u](int j, int k) {
    if (!old.slices.contains(k)) return false;
    const Range was = old.lines[k - old.slices.lo], now = key.lines[k - key.slices.lo];
    return cut_u ? was == now : (was.contains(j) && now.contains(j));  // cut u: the slice's i range
  };
  auto encode_with = [&](auto* previous) {
    using V = typename std::remove_pointer_t<decltype(previous)>::Voxel;
    ReuseLines<V> reuse;
    if (comparable && previous) reuse = {previous, same};
    rle_ = encode_rle<V>(in, reuse);
  };
  if (o.shading) {
    auto* prev = std::get_if<RleVolume<VoxelShaded>>(&rle_);
    RleVolume<VoxelShaded> kept = prev ? std::move(*prev) : RleVolume<VoxelShaded>{};
    encode_with(prev ? &kept : static_cast<RleVolume<VoxelShaded>*>(nullptr));
  } else {
    auto* prev = std::get_if<RleVolume<VoxelUnshaded>>(&rle_);
    RleVolume<VoxelUnshaded> kept = prev ? std::move(*prev) : RleVolume<VoxelUnshaded>{};
    encode_with(prev ? &kept : static_cast<RleVolume<VoxelUnshaded>*>(nullptr));
  }
  key_ = std::move(key);
}

template <class Voxel>
void ModuleRenderer::composite(const RleVolume<Voxel>& rle, const ViewFactorization& f, const Partition& part,
                               const Module& m, const FrameTables& frame, const ModuleRenderOptions& o,
                               IntermediateImage& out, ModuleRenderStats* st, RowSpans* written) {
  CompositeStats cs;
  // Volume blocks: a pixel put back after a slice holds what this frame composited before (inside the
  // spans) or zero, so the spans the slices grow still hold every non-zero pixel.
  cs.written = written;
  const float ert = blend_ert(o.blend, o.ert_threshold, frame.transparent_class);
  if (part.compositing != Compositing::over) {
    // Strips and slabs: every window pixel takes every slice of the module.
    composite_slices(rle, f, frame, ert, m.slices.lo, m.slices.hi, out, &cs, o.blend);
  } else {
    // Volume blocks: slice k's sample at pixel p (along the cut axis) is this
    // block's when its lower tap l = p - o(k) - 1 lies in the owned lines (the
    // first block also l = -1). The stored lines [s.lo, s.hi) touch lower taps
    // [s.lo - 1, s.hi - 1]; the others' pixels among them are put back.
    const bool cut_u = part.cut_axis == CutAxis::u;
    const int n_other = cut_u ? f.nj : f.ni;  // voxels per line
    const int C = out.channels;
    const Range win_cut = cut_u ? Range{out.u0, out.u0 + out.width} : Range{out.v0, out.v0 + out.height};
    const Range win_other = cut_u ? Range{out.v0, out.v0 + out.height} : Range{out.u0, out.u0 + out.width};
    for (int n = 0; n < f.nk; ++n) {
      const int k = f.slice_at(n);  // front to back
      const Range own = m.owned_at(k);
      if (own.empty() || !key_.slices.contains(k)) continue;
      const Range stored = key_.lines[k - key_.slices.lo];
      if (stored.empty()) continue;
      // The renderer's integer offsets (render/slice_compositing.cpp): floor(offset(k)).
      const int oc = static_cast<int>(std::floor(cut_u ? f.offset_u(k) : f.offset_v(k)));
      const int oo = static_cast<int>(std::floor(cut_u ? f.offset_v(k) : f.offset_u(k)));
      const int tap_lo = own.lo == 0 ? -1 : own.lo;  // first owned lower tap
      const Range left = intersect(Range{stored.lo + oc, tap_lo + oc + 1}, win_cut);       // taps [s.lo-1, tap_lo)
      const Range right = intersect(Range{own.hi + oc + 1, stored.hi + oc + 1}, win_cut);  // taps [own.hi, s.hi-1]
      const Range across = intersect(Range{oo, oo + n_other + 1}, win_other);
      saved_.clear();
      for (Range side : {left, right})
        for_pixels(out, cut_u, side, across, [&](int x, int y) {
          const float* p = out.row(y) + size_t(x) * C;
          saved_.insert(saved_.end(), p, p + C);
        });
      composite_slices(rle, f, frame, ert, k, k + 1, out, &cs, o.blend);
      size_t at = 0;  // read position in saved_
      for (Range side : {left, right})
        for_pixels(out, cut_u, side, across, [&](int x, int y) {
          float* p = out.row(y) + size_t(x) * C;
          const bool was = opaque(saved_[at + C - 1], ert), now = opaque(p[C - 1], ert);
          std::copy(saved_.begin() + at, saved_.begin() + at + C, p);
          at += C;
          if (now && !was) rebuild_links(out, y, ert);  // another block's sample made it opaque
        });
    }
  }
  st->voxels_composited = cs.voxels_composited;
  st->pixels_skipped_opaque = cs.opaque_skipped;
}

bool renders_from_whole_encoding(const Partition& part) { return part.compositing != Compositing::over; }

void render_module_from(const AnyRle& whole, const ViewFactorization& f, const Partition& part, int rank,
                        const ClassificationTable& table, const FrameTables& frame,
                        const ModuleRenderOptions& options, IntermediateImage& out, ModuleRenderStats* stats,
                        RowSpans* written) {
  if (!renders_from_whole_encoding(part))
    throw std::invalid_argument("render_module_from: volume blocks need their own encoding");
  const Module& m = part.modules.at(rank);
  ModuleRenderStats local;
  if (m.empty || m.region_u.empty() || m.region_v.empty()) {
    out.reset(0, 0, 0, 0, module_channels(table, options));  // no voxels, no pixels: no work
    if (written) written->none(0);
  } else {
    // Only what the last frame wrote is cleared (at 512x512, P = 1: 5 MiB of floats otherwise).
    reset_window(out, m, module_channels(table, options), options.blend, written);
    auto t0 = std::chrono::steady_clock::now();
    CompositeStats cs;
    cs.written = grown_spans(written, options.blend);
    std::visit([&](const auto& rle) {
      using R = std::decay_t<decltype(rle)>;
      if constexpr (std::is_same_v<R, std::monostate>) {
        throw std::invalid_argument("render_module_from: no encoding");
      } else {
        if (rle.axis_k != f.axis_k) throw std::invalid_argument("render_module_from: encoding of another axis");
        composite_slices(rle, f, frame, blend_ert(options.blend, options.ert_threshold, frame.transparent_class),
                         m.slices.lo, m.slices.hi, out, &cs, options.blend);
        local.rle_bytes = rle.bytes();
        local.stored_voxels = rle.stored_voxels;
      }
    }, whole);
    local.composite_ms = ms_since(t0);
    local.voxels_composited = cs.voxels_composited;
    local.pixels_skipped_opaque = cs.opaque_skipped;
  }
  if (stats) *stats = local;
}

bool ModuleRenderer::prepare(const ViewFactorization& f, const Partition& part, int rank, const ModuleVoxels& voxels,
                             const ClassificationTable& table, uint64_t table_version,
                             const ModuleRenderOptions& options, double* encode_ms) {
  if (encode_ms) *encode_ms = 0;
  check_inputs(f, part, rank, voxels, options);
  const Module& m = part.modules[rank];
  if (m.empty || m.region_u.empty() || m.region_v.empty() || covers(f, part, m, table_version, options)) return false;
  auto t0 = std::chrono::steady_clock::now();
  encode(f, part, m, voxels, table, table_version, options);
  if (encode_ms) *encode_ms = ms_since(t0);
  return true;
}

// At most 1 / kLacksLittle of module m's needed lines are missing from the cached encoding's.
constexpr int64_t kLacksLittle = 8;
bool ModuleRenderer::lacks_little(const Module& m) const {
  int64_t needed = 0, lacking = 0;
  for (int k = m.slices.lo; k < m.slices.hi; ++k) {
    const Range n = m.needed_at(k);
    const Range cached = key_.slices.contains(k) ? key_.lines[k - key_.slices.lo] : Range{};
    needed += n.size();
    lacking += n.size() - intersect(n, cached).size();
  }
  return lacking * kLacksLittle <= needed;
}

int ModuleRenderer::prepare_part(const ViewFactorization& f, const Partition& part, int rank,
                                 const ModuleVoxels& voxels, const ClassificationTable& table, uint64_t table_version,
                                 const ModuleRenderOptions& o, int k_stored, int max_slices, double* encode_ms) {
  if (encode_ms) *encode_ms = 0;
  check_inputs(f, part, rank, voxels, o);
  const Module& m = part.modules[rank];
  // An encoding of this axis that holds most of the module's lines, and that the turn's frame can bring up
  // to date (encode(): it copies the lines it holds and encodes those it lacks), is not built again a part
  // at a time: a stored module's encoding holds the lines of the views seen, and parts rebuilt it whole
  // from the halo lines on every turn of every pass. (The test reads the key's fields: with a key built for
  // it each frame, two vectors, a steady pass's median frame at P = 2 was 2.42 against 2.31 ms without
  // parts ahead, engine 256; reading the fields, 2.04 / 2.05.) One that lacks more, the axis seen from its
  // other side, say, still gets its parts: the turn would encode them all at once.
  const bool updatable = voxels.stored_lines && same_options(key_, f, part, table_version, o) && lacks_little(m);
  if (m.empty || m.region_u.empty() || m.region_v.empty() || updatable || covers(f, part, m, table_version, o)) {
    pending_ = std::monostate{}, pending_key_ = Key{}, pending_end_ = 0;
    return 0;
  }
  const bool cut_u = part.cut_axis == CutAxis::u;
  const int n_cut = cut_u ? f.ni : f.nj;
  // Still the same construction: this module's key so far, its needs inside the lines encoded.
  Key& key = pending_key_;
  const bool same = key.slices == m.slices && pending_end_ >= m.slices.lo &&
                    covers(key, f, part, m, table_version, o, pending_end_);
  if (!same) {
    key = key_for(f, part, m, table_version, o);
    pending_ = std::monostate{};
    pending_end_ = m.slices.lo;
    // Appended parts must cover the same lines: (cut v) every line the module's slices may keep.
    pending_span_ = Range{0, n_cut};
    if (!cut_u) {
      pending_span_ = Range{INT_MAX, INT_MIN};
      for (int k = m.slices.lo; k < m.slices.hi; ++k) {
        const Range r = halo_lines(m, k, n_cut, o.halo_margin);
        if (!r.empty()) pending_span_ = Range{std::min(pending_span_.lo, r.lo), std::max(pending_span_.hi, r.hi)};
      }
      if (pending_span_.empty()) pending_span_ = Range{0, 0};
    }
  }
  const int k0 = pending_end_, k1 = std::min({k_stored, k0 + std::max(1, max_slices), m.slices.hi});
  if (k1 > k0) {
    auto t0 = std::chrono::steady_clock::now();
    // The lines of the span the construction started with (a later module's that leave it: the turn's
    // frame finds them missing and encodes them, as without the parts).
    const Range j_span = pending_span_;
    for (int k = k0; k < k1; ++k) {
      const Range r = fresh_lines(m, k, n_cut, o.halo_margin, voxels);
      key.lines[k - m.slices.lo] = cut_u ? r : intersect(r, j_span);
    }
    const VoxelVisibility visible = blend_visibility(o.blend, table, o.min_opacity);
    const EncodeInput in = module_input(f, part, voxels, table, visible, k0, k1, &key.lines, m.slices.lo, j_span);
    auto append = [&](auto kind) {
      using V = decltype(kind);
      if (!std::holds_alternative<RleVolume<V>>(pending_)) pending_ = RleVolume<V>{};
      const RleVolume<V> next = encode_rle<V>(in);
      append_slices(std::get<RleVolume<V>>(pending_), next);
    };
    if (o.shading) append(VoxelShaded{});
    else append(VoxelUnshaded{});
    pending_end_ = k1;
    if (encode_ms) *encode_ms = ms_since(t0);
  }
  if (pending_end_ < m.slices.hi) return m.slices.hi - pending_end_;
  rle_ = std::move(pending_);
  key_ = std::move(key);
  pending_ = std::monostate{}, pending_key_ = Key{}, pending_end_ = 0;
  return 0;
}

void ModuleRenderer::render(const ViewFactorization& f, const Partition& part, int rank, const ModuleVoxels& voxels,
                            const ClassificationTable& table, uint64_t table_version, const FrameTables& frame,
                            const ModuleRenderOptions& options, IntermediateImage& out, ModuleRenderStats* stats,
                            RowSpans* written) {
  ModuleRenderStats local;
  local.encoded = prepare(f, part, rank, voxels, table, table_version, options, &local.encode_ms);
  const Module& m = part.modules[rank];
  const int C = module_channels(table, options);
  if (m.empty || m.region_u.empty() || m.region_v.empty()) {
    out.reset(0, 0, 0, 0, C);  // no voxels, no pixels: no work
    if (written) written->none(0);
  } else {
    reset_window(out, m, C, options.blend, written);
    RowSpans* grown = grown_spans(written, options.blend);
    auto t0 = std::chrono::steady_clock::now();
    if (options.shading)
      composite(std::get<RleVolume<VoxelShaded>>(rle_), f, part, m, frame, options, out, &local, grown);
    else
      composite(std::get<RleVolume<VoxelUnshaded>>(rle_), f, part, m, frame, options, out, &local, grown);
    local.composite_ms = ms_since(t0);
  }
  local.rle_bytes = rle_bytes();
  if (auto* a = std::get_if<RleVolume<VoxelUnshaded>>(&rle_)) local.stored_voxels = a->stored_voxels;
  if (auto* b = std::get_if<RleVolume<VoxelShaded>>(&rle_)) local.stored_voxels = b->stored_voxels;
  if (stats) *stats = local;
}

}  // namespace sw
