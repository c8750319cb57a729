// post_classification.cpp: the post-classified slice-compositing loop (see post_classification.h).
//
// Per slice, each voxel line a row needs is fetched once into a dense scratch line of slots
// {position, diffuse, specular, stored} laid out by the pixel it feeds (slot s: voxel
// s - 1 + u_lo - io, the left tap of pixel s and the right tap of pixel s - 1), as in
// slice_compositing.cpp; a line serves two rows (B of row v, A of row v + 1). Each open pixel of
// the rows' run spans then blends its four slots with the slice's weights, classifies the sample
// and composites it.
#include "render/post_classification.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <type_traits>

#include "render/simd.h"

#if defined(__SSE__)
#include <xmmintrin.h>
#endif

namespace sw {

bool post_classification_applies(const ClassificationTable& t, BlendMode m) {
  const size_t values = t.value_count > 0 ? size_t(t.value_count) : t.alpha.size();
  return m == BlendMode::composite && values == t.alpha.size() && !t.alpha.empty();
}

VoxelVisibility post_visibility(const ClassificationTable& t, float min_opacity) {
  const int n = static_cast<int>(t.alpha.size());
  int first = n, last = -1;  // the hull of the visible classes, in value order
  for (int c = 0; c < n; ++c)
    if (t.alpha[c] > min_opacity) first = std::min(first, c), last = c;
  VoxelVisibility v;
  v.alpha.assign(n, 0.0f);
  for (int c = first; c <= last; ++c) v.alpha[c] = 1.0f;
  v.min_opacity = 0.5f;
  v.keep_footprint = true;
  return v;
}

void build_post_tables(const ClassificationTable& t, const FrameTables& frame, float min_opacity, int channels,
                       PostTables* out) {
  if (channels != 2 && channels != 4) throw std::invalid_argument("build_post_tables: 2 or 4 channels");
  const int n = static_cast<int>(t.alpha.size());
  const int C = channels;
  out->channels = C;
  out->shade = frame.shade.empty() ? nullptr : frame.shade.data();
  const bool placed = !t.value_axis.empty();
  out->position.assign(size_t(n) + 1, -1.0f);  // the transparent class is not a value
  for (int c = 0; c < n; ++c) out->position[c] = placed ? t.value_axis[c] : float(c);
  const float* src = C == 2 ? frame.grey.data() : frame.rgba.data();  // per class, corrected and premultiplied
  auto class_entry = [&](int c, int ch) { return t.alpha[c] > min_opacity ? src[size_t(c) * C + ch] : 0.0f; };
  // Uniform classes: an entry per class. Placed classes: kMaxClasses entries evenly over the value
  // axis, each the classes either side of it interpolated linearly.
  out->count = placed ? std::max(n, kMaxClasses) : n;
  out->scale = n > 1 ? float(out->count - 1) / float(n - 1) : 0.0f;
  out->entry.assign(size_t(out->count + 1) * C, 0.0f);
  for (int e = 0; e < out->count; ++e) {
    float* dst = &out->entry[size_t(e) * C];
    if (!placed) {
      for (int ch = 0; ch < C; ++ch) dst[ch] = class_entry(e, ch);
      continue;
    }
    const float p = out->count > 1 ? float(e) * float(n - 1) / float(out->count - 1) : 0.0f;
    const int hi = std::clamp(int(std::upper_bound(t.value_axis.begin(), t.value_axis.end(), p) - t.value_axis.begin()),
                              1, n - 1);
    const int lo = hi - 1;
    const float span = t.value_axis[hi] - t.value_axis[lo];
    const float w = span > 0 ? std::clamp((p - t.value_axis[lo]) / span, 0.0f, 1.0f) : 0.0f;
    for (int ch = 0; ch < C; ++ch) dst[ch] = class_entry(lo, ch) + w * (class_entry(hi, ch) - class_entry(lo, ch));
  }
  std::copy_n(out->entry.end() - 2 * C, C, out->entry.end() - C);  // the repeated last entry
}

const float* normal_directions() {
  static const std::vector<float> table = [] {
    std::vector<float> d(size_t(kNormalCount + 1) * 3, 0.0f);  // kNoNormal: the zero vector
    for (int c = 0; c < kNormalCount; ++c) {
      const Vec3 n = decode_normal(uint16_t(c));
      d[size_t(c) * 3] = float(n.x), d[size_t(c) * 3 + 1] = float(n.y), d[size_t(c) * 3 + 2] = float(n.z);
    }
    return d;
  }();
  return table.data();
}

namespace {

struct Span {
  int begin, end;  // [begin, end)
};

constexpr float kMissing = -3e38f;  // a slot's position when no voxel is stored there: any weight of it
                                   // takes the sample's position below zero, i.e. "a tap is missing"

// PostLine Definition: one fetched voxel line: 4 floats per slot {position, diffuse factor, specular
// term, 0} (the shading terms of the voxel's normal, FrameTables::shade; 1 and 0 unshaded), position
// kMissing where nothing is stored; the slot spans written and the pixel spans its runs reach.
struct PostLine {
  int j = std::numeric_limits<int>::min();  // line held (min: none)
  std::vector<float> slots;
  std::vector<Span> written;
  std::vector<Span> pixels;
  void reset_slots(size_t from, size_t to) {
    for (size_t n = from; n < to; ++n) {
      float* p = &slots[n * 4];
      p[0] = kMissing, p[1] = 1.0f, p[2] = p[3] = 0.0f;
    }
  }
  void clear() {
    for (const Span& s : written) reset_slots(size_t(s.begin), size_t(s.end));
    written.clear();
    pixels.clear();
    j = std::numeric_limits<int>::min();
  }
};

// 64 bits of a row's open bits from bit p on (bits_at); null: none open.
inline uint64_t open_bits(const uint64_t* w, int p) { return w ? bits_at(w, p) : 0; }

// Fetches line (j, k) into `out` (reset): the slots pixels open in row o0 or o1 (null: none) read.
template <class Voxel>
void fetch_line(const RleVolume<Voxel>& rle, int j, int k, const PostTables& t, int io, int u_lo, int width,
                const uint64_t* o0, const uint64_t* o1, const float* mag, PostLine* out) {
  out->j = j;
  if (!rle.has_line(j, k)) return;
  const size_t li = rle.line_index(j, k);
  const int slot_of_i = io - u_lo + 1;  // slot = i + slot_of_i, slots [0, width]
  const float* const dirs = mag ? normal_directions() : nullptr;  // once per line, not per sample
  for (uint32_t n = rle.line_runs[li]; n < rle.line_runs[li + 1]; ++n) {
    const Run& r = rle.runs[n];
    const int i0 = std::max(r.begin, -slot_of_i), i1 = std::min(r.end, width + 1 - slot_of_i);
    if (i0 >= i1) continue;
    const int s0 = i0 + slot_of_i, s1 = i1 + slot_of_i;
    const Voxel* vx = rle.voxels.data() + r.data + (i0 - r.begin) - s0;  // voxel of slot s: vx[s]
    bool any = false;
    for (int p = s0; p < s1; p += 64) {
      // Slot s feeds pixels s - 1 and s: needed while one of them is open in a row the line serves.
      const uint64_t open = open_bits(o0, p) | open_bits(o1, p);  // pixels p .. p + 63
      uint64_t need = open | (p > 0 ? open_bits(o0, p - 1) | open_bits(o1, p - 1) : open << 1);
      if (s1 - p < 64) need &= (uint64_t(1) << (s1 - p)) - 1;
      any |= need != 0;
      for (; need; need &= need - 1) {
        const int s = p + __builtin_ctzll(need);
        const float pos = t.position[vx[s].cls];
        if (pos < 0) continue;  // a gap inside the run: not stored
        float* dst = out->slots.data() + size_t(s) * 4;
        dst[0] = pos;
        if constexpr (std::is_same_v<Voxel, VoxelShaded>) {
          if (t.shade) {
            if (mag) {  // the gradient m n (its code's direction n, its magnitude m), blended as a vector
              const float m = mag[(vx + s) - rle.voxels.data()];
              const float* n = dirs + size_t(vx[s].normal) * 3;
              dst[1] = m * n[0], dst[2] = m * n[1], dst[3] = m * n[2];
            } else {
              dst[1] = t.shade[size_t(vx[s].normal) * 2], dst[2] = t.shade[size_t(vx[s].normal) * 2 + 1];
            }
          }
        }
      }
    }
    if (!any) continue;  // behind opaque pixels in both rows
    if (!out->written.empty() && out->written.back().end == s0) out->written.back().end = s1;
    else out->written.push_back({s0, s1});
    // Pixel x reads slots x and x + 1.
    const int b = std::max(s0 - 1, 0), e = std::min(s1, width);
    if (b >= e) continue;
    if (!out->pixels.empty() && out->pixels.back().end >= b) out->pixels.back().end = std::max(out->pixels.back().end, e);
    else out->pixels.push_back({b, e});
  }
}

// The shading terms of direction (x, y, z), interpolated bilinearly between the four normal codes
// around its octahedral position (encode_normal's grid, clamped at its edges); unlit when zero.
inline void shade_bilinear(const float* shade, float x, float y, float z, float* d, float* sp) {
  const float l1 = std::fabs(x) + std::fabs(y) + std::fabs(z);
  if (!(l1 > 0.0f) || !(l1 < 3e38f)) {
    *d = shade[size_t(kNoNormal) * 2], *sp = shade[size_t(kNoNormal) * 2 + 1];
    return;
  }
  float px = x / l1, py = y / l1;
  if (z < 0.0f) {
    const float ox = (1.0f - std::fabs(py)) * (px >= 0.0f ? 1.0f : -1.0f);
    const float oy = (1.0f - std::fabs(px)) * (py >= 0.0f ? 1.0f : -1.0f);
    px = ox, py = oy;
  }
  constexpr int last = (1 << kNormalBits) - 1;
  constexpr float half_cells = 0.5f * float(last);
  const float gx = std::clamp((px + 1.0f) * half_cells, 0.0f, float(last)), gy = std::clamp((py + 1.0f) * half_cells, 0.0f, float(last));
  const int x0 = std::min(int(gx), last - 1), y0 = std::min(int(gy), last - 1);
  const float fx = gx - float(x0), fy = gy - float(y0);
  const float* r0 = shade + size_t((y0 << kNormalBits) | x0) * 2;
  const float* r1 = r0 + (size_t(1) << kNormalBits) * 2;
  const float w00 = (1 - fx) * (1 - fy), w01 = fx * (1 - fy), w10 = (1 - fx) * fy, w11 = fx * fy;
  *d = w00 * r0[0] + w01 * r0[2] + w10 * r1[0] + w11 * r1[2];
  *sp = w00 * r0[1] + w01 * r0[3] + w10 * r1[1] + w11 * r1[3];
}

// One pixel: the sample of taps A[x], A[x+1], B[x], B[x+1], classified, lit and put under I.
// Returns whether a visible sample was composited. Every caller evaluates this same expression.
template <int C, bool Magnitudes>
inline bool composite_pixel(float* px, const float* a, const float* b, const float w[4], const PostTables& t) {
  const v4 al = load_sample<4>(a), ar = load_sample<4>(a + 4), bl = load_sample<4>(b), br = load_sample<4>(b + 4);
  v4 s = w[0] * al;
  s = w[1] * ar + s;
  s = w[2] * bl + s;
  s = w[3] * br + s;
  if (!(s[0] >= 0.0f)) return false;  // a tap of weight is not stored: transparent (post_classification.h)
  const float x = std::min(s[0] * t.scale, float(t.count - 1));
  const int i = int(x);
  const float f = x - float(i);
  const sample_t<C> e0 = load_sample<C>(&t.entry[size_t(i) * C]), e1 = load_sample<C>(&t.entry[size_t(i + 1) * C]);
  const sample_t<C> e = (e1 - e0) * f + e0;
  const float alpha = e[C - 1];
  if (!(alpha > 0.0f)) return false;
  float diffuse = s[1], specular = s[2];
  if constexpr (Magnitudes) {  // lanes 1-3 hold sum w m n: the interpolated gradient (negated), lit by its code
    shade_bilinear(t.shade, s[1], s[2], s[3], &diffuse, &specular);
  }
  sample_t<C> lit = e * diffuse + specular * alpha;  // colour * alpha * diffuse + alpha * specular (interpolated)
  lit[C - 1] = alpha;
  const sample_t<C> acc = load_sample<C>(px);
  store_sample<C>(px, (1.0f - acc[C - 1]) * lit + acc);  // I += (1 - I_alpha) S
  return true;
}

template <class Voxel, int C, bool Magnitudes>
void composite_impl(const RleVolume<Voxel>& rle, const ViewFactorization& f, const PostTables& t, float ert,
                    int k_begin, int k_end, IntermediateImage& img, CompositeStats* stats, const float* mag) {
  const FlushSubnormals flush;
  const int width = img.width;
  const int u_lo = img.u0, v_lo = img.v0, v_hi = img.v0 + img.height;
  if (width <= 0 || img.height <= 0) return;
  thread_local PostLine lines[2];
  for (PostLine& l : lines) {
    l.clear();
    if (l.slots.size() < size_t(width + 2) * 4) {
      l.slots.resize(size_t(width + 2) * 4);
      l.reset_slots(0, size_t(width + 2));
    }
  }
  uint64_t composited = 0, skipped = 0;
  std::vector<Span> spans;
  k_begin = std::max(k_begin, rle.k_begin);
  k_end = std::min(k_end, rle.k_end);
  for (int n = 0; n < f.nk; ++n) {
    const int k = f.slice_at(n);  // front to back
    if (k < k_begin || k >= k_end) continue;
    const ViewFactorization::Shift sh = f.shift(k);
    const int io = sh.io, jo = sh.jo;
    const float fu = sh.fu, fv = sh.fv;
    // The weights of slice_compositing: A = line v-jo-1 (fv), B = line v-jo (1-fv); left tap i-1 (fu).
    const float w[4] = {fv * fu, fv * (1 - fu), (1 - fv) * fu, (1 - fv) * (1 - fu)};
    const int row_lo = std::max(v_lo, rle.j_begin + jo), row_hi = std::min(v_hi, rle.j_end + jo + (fv > 0 ? 1 : 0));
    for (PostLine& l : lines) l.clear();
    // The line j, fetched (one of the two buffers, never `keep`'s).
    auto line = [&](int j, const PostLine* keep) -> PostLine* {
      for (PostLine& l : lines)
        if (l.j == j) return &l;
      PostLine* l = &lines[0] == keep ? &lines[1] : &lines[0];
      l->clear();
      // Its rows: B of row j + jo, A of row j + jo + 1 (when fv > 0).
      auto open_of = [&](int w) -> const uint64_t* { return w >= v_lo && w < v_hi ? img.open_row(w - v_lo) : nullptr; };
      fetch_line(rle, j, k, t, io, u_lo, width, open_of(j + jo), fv > 0 ? open_of(j + jo + 1) : nullptr, mag, l);
      return l;
    };
    for (int v = row_lo; v < row_hi; ++v) {
      const int y = v - v_lo;
      uint64_t* open = img.open_row(y);
      if (first_open(img, y, 0) >= width) {
        skipped += width;
        continue;
      }
      PostLine* a = fv > 0 ? line(v - jo - 1, nullptr) : nullptr;  // B of the row before, when it was fetched
      PostLine* b = line(v - jo, a);
      spans.clear();
      if (a) spans.insert(spans.end(), a->pixels.begin(), a->pixels.end());
      spans.insert(spans.end(), b->pixels.begin(), b->pixels.end());
      if (spans.empty()) continue;
      std::sort(spans.begin(), spans.end(), [](Span p, Span q) { return p.begin < q.begin; });
      // A line not fetched reads as the zero slots of an empty buffer: weight fv = 0 then.
      const float* sa = a ? a->slots.data() : b->slots.data();
      const float* sb = b->slots.data();
      const float wa[4] = {a ? w[0] : 0.0f, a ? w[1] : 0.0f, w[2], w[3]};
      float* row = img.row(y);
      int done = 0;  // pixels before this are visited
      for (const Span& sp : spans) {
        int x = std::max(sp.begin, done);
        const int e = sp.end;
        while (true) {
          x = next_set_bit(open, x);  // the sentinel at `width` is set
          if (x >= e) break;
          float* px = row + size_t(x) * C;
          if (composite_pixel<C, Magnitudes>(px, sa + size_t(x) * 4, sb + size_t(x) * 4, wa, t)) {
            ++composited;
            if (px[C - 1] >= ert) img.set_open(y, x, false);
          }
          ++x;
        }
        done = std::max(done, e);
      }
    }
  }
  for (PostLine& l : lines) l.clear();
  if (stats) {
    stats->voxels_composited += composited;
    stats->opaque_skipped += skipped;
  }
}

}  // namespace

template <class Voxel>
std::vector<float> encoding_magnitudes(const RleVolume<Voxel>& rle, const std::vector<float>& per_voxel) {
  int n[3];
  n[rle.axis_i] = rle.ni, n[rle.axis_j] = rle.nj, n[rle.axis_k] = rle.nk;
  if (per_voxel.size() != size_t(n[0]) * n[1] * n[2])
    throw std::invalid_argument("encoding_magnitudes: not one magnitude per voxel of the encoded volume");
  size_t stride[3] = {1, size_t(n[0]), size_t(n[0]) * n[1]};
  std::vector<float> out(rle.voxels.size(), 0.0f);
  for (int k = rle.k_begin; k < rle.k_end; ++k)
    for (int j = rle.j_begin; j < rle.j_end; ++j) {
      const size_t li = rle.line_index(j, k);
      const size_t base = size_t(j) * stride[rle.axis_j] + size_t(k) * stride[rle.axis_k];
      for (uint32_t r = rle.line_runs[li]; r < rle.line_runs[li + 1]; ++r) {
        const Run& run = rle.runs[r];
        for (int i = run.begin; i < run.end; ++i)
          out[run.data + size_t(i - run.begin)] = per_voxel[base + size_t(i) * stride[rle.axis_i]];
      }
    }
  return out;
}

template <class Voxel>
void composite_slices_post(const RleVolume<Voxel>& rle, const ViewFactorization& f, const PostTables& tables,
                           float ert_threshold, int k_begin, int k_end, IntermediateImage& image,
                           CompositeStats* stats, const float* magnitudes) {
  if (image.channels != tables.channels)
    throw std::invalid_argument("composite_slices_post: the image's channels are not the tables'");
  if (!std::is_same_v<Voxel, VoxelShaded> || !tables.shade) magnitudes = nullptr;  // nothing to weight
  const int C = image.channels;
  if (C == 2 && magnitudes)
    composite_impl<Voxel, 2, true>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats, magnitudes);
  else if (C == 2)
    composite_impl<Voxel, 2, false>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats, nullptr);
  else if (magnitudes)
    composite_impl<Voxel, 4, true>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats, magnitudes);
  else
    composite_impl<Voxel, 4, false>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats, nullptr);
}

template void composite_slices_post(const RleVolume<VoxelUnshaded>&, const ViewFactorization&, const PostTables&,
                                    float, int, int, IntermediateImage&, CompositeStats*, const float*);
template void composite_slices_post(const RleVolume<VoxelShaded>&, const ViewFactorization&, const PostTables&,
                                    float, int, int, IntermediateImage&, CompositeStats*, const float*);
template std::vector<float> encoding_magnitudes(const RleVolume<VoxelUnshaded>&, const std::vector<float>&);
template std::vector<float> encoding_magnitudes(const RleVolume<VoxelShaded>&, const std::vector<float>&);

}  // namespace sw
