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

}  // namespace

void ModuleRenderer::invalidate() {
  key_ = Key{};
  rle_ = std::monostate{};
}

size_t ModuleRenderer::rle_bytes() const {
  if (auto* a = std::get_if<RleVolume<VoxelUnshaded>>(&rle_)) return a->bytes();
  if (auto* b = std::get_if<RleVolume<VoxelShaded>>(&rle_)) return b->bytes();
  return 0;
}

bool ModuleRenderer::covers(const ViewFactorization& f, const Partition& part, const Module& m,
                            uint64_t table_version, const ModuleRenderOptions& o) const {
  if (key_.axis_k != f.axis_k || key_.cut != part.cut_axis || key_.table_version != table_version ||
      key_.min_opacity != o.min_opacity || key_.shaded != o.shading || key_.blend != o.blend)
    return false;
  if (!contains_range(key_.slices, m.slices)) return false;
  for (int k = m.slices.lo; k < m.slices.hi; ++k)
    if (!contains_range(key_.lines[k - key_.slices.lo], m.needed_at(k))) return false;
  return true;
}

void ModuleRenderer::encode(const ViewFactorization& f, const Partition& part, const Module& m,
                            const ModuleVoxels& voxels, const ClassificationTable& table, uint64_t table_version,
                            const ModuleRenderOptions& o) {
  const bool cut_u = part.cut_axis == CutAxis::u;
  const int n_cut = cut_u ? f.ni : f.nj;  // voxel lines per slice along the cut axis
  Key key;
  key.axis_k = f.axis_k;
  key.cut = part.cut_axis;
  key.slices = m.slices;
  key.table_version = table_version;
  key.min_opacity = o.min_opacity;
  key.shaded = o.shading;
  key.blend = o.blend;
  key.lines.resize(m.slices.size());
  const VoxelVisibility visible = blend_visibility(o.blend, table, o.min_opacity);
  // Lines the cached encoding holds identically (same axis, cut, classification and
  // line range) are copied from it: after a repartition only the lines that entered
  // the module are read and encoded. Not with keep_footprint: a line's runs then
  // depend on its neighbour lines, which a module's storage may have gained since.
  const bool comparable = key_.axis_k == key.axis_k && key_.cut == key.cut && key_.table_version == table_version &&
                          key_.min_opacity == o.min_opacity && key_.shaded == o.shading && key_.blend == o.blend &&
                          !visible.keep_footprint;
  Range j_span{INT_MAX, INT_MIN};  // lines j stored (cut v)
  for (int k = m.slices.lo; k < m.slices.hi; ++k) {
    Range need = m.needed_at(k);
    Range r = need.empty() ? Range{} : intersect(Range{need.lo - o.halo_margin, need.hi + o.halo_margin}, Range{0, n_cut});
    const bool cached = comparable && key_.slices.contains(k);
    if (cached && contains_range(key_.lines[k - key_.slices.lo], need)) {
      r = key_.lines[k - key_.slices.lo];  // the cached lines still hold its needs: kept, runs copied below
    } else if (voxels.stored_lines && cached) {
      // A slice that left its cached lines takes every line the source stores: it then lasts
      // as long as the store (a distributed store's slices keep their lines while they hold
      // the module's needs). With the halo margin alone, CThead 256's slices left it every
      // 3 degrees of an orbit at P = 2, each time an encoding (1.3-1.8 ms) with no voxel
      // moved. Not for a whole new encoding (a new transfer function): the stored lines are
      // up to twice the needed ones, and a TF editor's frames encoded 13 ms more at P = 2.
      r = intersect(voxels.stored_lines(k), Range{0, n_cut});
    } else if (voxels.stored_lines && !r.empty()) {
      r = intersect(r, voxels.stored_lines(k));  // never a line the source does not hold
    }
    key.lines[k - m.slices.lo] = r;
    if (!r.empty()) j_span = Range{std::min(j_span.lo, r.lo), std::max(j_span.hi, r.hi)};
  }

  EncodeInput in;
  in.classes = voxels.classes;
  in.normals = voxels.normals;
  in.dims = voxels.dims;
  in.alpha = &visible.alpha;
  in.min_opacity = visible.min_opacity;
  in.keep_footprint = visible.keep_footprint;
  in.axis_k = f.axis_k;
  in.k_begin = m.slices.lo;
  in.k_end = m.slices.hi;
  in.line_source = voxels.line_source;
  in.region = &table.region;
  const std::vector<Range>& lines = key.lines;  // captured by the line filter below
  const int k0 = m.slices.lo;
  if (cut_u) {
    // Lines are i: keep [lo, hi) of every line j of slice k.
    in.j_begin = 0;
    in.j_end = f.nj;
    in.line_range = [&lines, k0](int, int k, int* a, int* b) {
      const Range r = lines[k - k0];
      *a = r.empty() ? 0 : r.lo;
      *b = r.empty() ? 0 : r.hi;
    };
  } else {
    // Lines are j: keep whole lines j in [lo, hi) of slice k.
    in.j_begin = j_span.empty() ? 0 : j_span.lo;
    in.j_end = j_span.empty() ? 0 : j_span.hi;
    in.line_range = [&lines, k0](int j, int k, int* a, int* b) {
      if (!lines[k - k0].contains(j)) *a = *b = 0;
    };
  }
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
                               IntermediateImage& out, ModuleRenderStats* st) {
  CompositeStats cs;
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
    const int C = module_channels(table, options);
    if (written) {  // only what the last frame wrote is cleared (at 512x512, P = 1: 5 MiB of floats otherwise)
      out.reset_zero_outside(m.region_u.lo, m.region_v.lo, m.region_u.size(), m.region_v.size(), C, *written);
      if (is_projection(options.blend)) written->all(out.height, out.width);
      else written->none(out.height);
    } else {
      out.reset(m.region_u.lo, m.region_v.lo, m.region_u.size(), m.region_v.size(), C);
    }
    auto t0 = std::chrono::steady_clock::now();
    CompositeStats cs;
    if (written && !is_projection(options.blend)) cs.written = written;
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

void ModuleRenderer::render(const ViewFactorization& f, const Partition& part, int rank, const ModuleVoxels& voxels,
                            const ClassificationTable& table, uint64_t table_version, const FrameTables& frame,
                            const ModuleRenderOptions& options, IntermediateImage& out, ModuleRenderStats* stats) {
  if (rank < 0 || rank >= part.ranks())
    throw std::invalid_argument("render_module: rank " + std::to_string(rank) + " outside the partition's " +
                                std::to_string(part.ranks()) + " modules");
  if (voxels.dims[f.axis_i] != f.ni || voxels.dims[f.axis_j] != f.nj || voxels.dims[f.axis_k] != f.nk)
    throw std::invalid_argument("render_module: voxel dims do not match the view factorization");
  if (!voxels.line_source && !voxels.classes) throw std::invalid_argument("render_module: no voxels given");
  if (options.shading && !voxels.line_source && !voxels.normals)
    throw std::invalid_argument("render_module: shading needs normals");
  const Module& m = part.modules[rank];
  const int C = module_channels(table, options);
  ModuleRenderStats local;
  if (m.empty || m.region_u.empty() || m.region_v.empty()) {
    out.reset(0, 0, 0, 0, C);  // no voxels, no pixels: no work
  } else {
    out.reset(m.region_u.lo, m.region_v.lo, m.region_u.size(), m.region_v.size(), C);
    if (!covers(f, part, m, table_version, options)) {
      auto t0 = std::chrono::steady_clock::now();
      encode(f, part, m, voxels, table, table_version, options);
      local.encode_ms = ms_since(t0);
      local.encoded = true;
    }
    auto t0 = std::chrono::steady_clock::now();
    if (options.shading)
      composite(std::get<RleVolume<VoxelShaded>>(rle_), f, part, m, frame, options, out, &local);
    else
      composite(std::get<RleVolume<VoxelUnshaded>>(rle_), f, part, m, frame, options, out, &local);
    local.composite_ms = ms_since(t0);
  }
  local.rle_bytes = rle_bytes();
  if (auto* a = std::get_if<RleVolume<VoxelUnshaded>>(&rle_)) local.stored_voxels = a->stored_voxels;
  if (auto* b = std::get_if<RleVolume<VoxelShaded>>(&rle_)) local.stored_voxels = b->stored_voxels;
  if (stats) *stats = local;
}

}  // namespace sw
