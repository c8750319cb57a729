// post_classification.cpp: the post-classified slice-compositing loop (see post_classification.h).
//
// Per slice, each voxel line a row needs is fetched once into a dense scratch line of slots
// {position, diffuse, specular, stored} laid out by the pixel it feeds (slot s: voxel
// s - 1 + u_lo - io, the left tap of pixel s and the right tap of pixel s - 1), as in
// slice_compositing.cpp; a line serves two rows (B of row v, A of row v + 1). Each open pixel of
// the rows' run spans then blends its four slots with the slice's weights, classifies the sample
// and composites it: one pixel at a time (composite_pixel), or, for colour with the gradients'
// magnitudes in an AVX2 build (cthead's ct-bone), 8 neighbouring pixels a step (composite_block8: the
// same steps in 8 lanes, branch-free up to the visible lanes' `over`). Given the encoding's PostRecords,
// those 8-pixel rows read their taps straight from the records under the runs instead, with no line
// fetched (composite_records; the renderer's path).
#include "render/post_classification.h"

#include <algorithm>
#include <climits>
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

float post_position(const ClassificationTable& t, int cls) {
  if (cls < 0 || size_t(cls) >= t.alpha.size()) return -1.0f;  // the transparent class is not a value
  return t.value_axis.empty() ? float(cls) : t.value_axis[size_t(cls)];
}

void build_post_tables(const ClassificationTable& t, const FrameTables& frame, float min_opacity, int channels,
                       PostTables* out) {
  if (channels != 2 && channels != 4) throw std::invalid_argument("build_post_tables: 2 or 4 channels");
  const int n = static_cast<int>(t.alpha.size());
  const int C = channels;
  out->channels = C;
  out->shade = frame.shade.empty() ? nullptr : frame.shade.data();
  const bool placed = !t.value_axis.empty();
  out->position.resize(size_t(n) + 1);
  for (int c = 0; c <= n; ++c) out->position[c] = post_position(t, c);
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
  // Direct lighting: build_frame_tables' lights turned into physical space (eye = M physical, M orthonormal).
  out->direct = false;
  out->lights.clear();
  const Shading& sh = t.shading;
  const auto& m = frame.world_from_physical.m;
  bool orthonormal = true;
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) {
      const double d = m[0][a] * m[0][b] + m[1][a] * m[1][b] + m[2][a] * m[2][b];
      orthonormal &= std::fabs(d - (a == b ? 1.0 : 0.0)) < 1e-9;
    }
  const double e = sh.shininess;
  if (frame.lit && out->shade && orthonormal && e == std::floor(e) && e >= 0 && e <= 1024) {
    out->direct = true;
    out->ambient = float(sh.ambient);
    out->power = unsigned(e);
    auto to_physical = [&](Vec3 v, float* o) {  // M^T v
      for (int a = 0; a < 3; ++a) o[a] = float(m[0][a] * v.x + m[1][a] * v.y + m[2][a] * v.z);
    };
    for (const Light& li : sh.lights) {
      const Vec3 l = normalize(li.direction);
      PostTables::Light pl;
      to_physical(l, pl.l);
      to_physical(normalize(l + Vec3{0, 0, 1}), pl.h);
      pl.kd = float(sh.diffuse * li.intensity), pl.ks = float(sh.specular * li.intensity);
      out->lights.push_back(pl);
    }
  }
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

// SpanList Definition: spans in a buffer that only grows (the fast path of push is a store; std::vector's
// push_back was an out-of-line call here).
struct SpanList {
  std::vector<Span> buf;
  size_t n = 0;
  bool empty() const { return n == 0; }
  Span& back() { return buf[n - 1]; }
  const Span* begin() const { return buf.data(); }
  const Span* end() const { return buf.data() + n; }
  size_t size() const { return n; }
  void clear() { n = 0; }
  void push(Span s) {
    if (n == buf.size()) buf.resize(2 * n + 16);
    buf[n++] = s;
  }
};

constexpr float kMissing = -3e38f;  // a slot's position when no voxel is stored there: any weight of it
                                   // takes the sample's position below zero, i.e. "a tap is missing"

// PostLine Definition: one fetched voxel line: a slot's 4 lanes {position, diffuse factor, specular term,
// 0} (the shading terms of the voxel's normal, FrameTables::shade; 1 and 0 unshaded; with magnitudes the
// gradient m n) at slots[s * slot + c * lane], position kMissing where nothing is stored; the slot spans
// written and the pixel spans its runs reach. Two layouts of the same 4 * plane floats: planes (slot 1,
// lane plane) so that 8 neighbouring slots' lane is one load (composite_block8), or a slot's 4 lanes side
// by side (slot 4, lane 1) so that the one-pixel loop reads a slot with one load (planes cost it four:
// +30% on mrbrain's post rows). plane >= width + 10 holds the slots a block past the last pixel reads,
// never written (kMissing).
struct PostLine {
  int j = std::numeric_limits<int>::min();  // line held (min: none)
  size_t plane = 0;
  size_t slot = 4, lane = 1;  // strides of the layout (floats)
  std::vector<float> slots;
  SpanList written;
  SpanList pixels;
  void reset_slots(size_t from, size_t to) {
    if (slot == 1) {
      std::fill(slots.begin() + from, slots.begin() + to, kMissing);
      std::fill(slots.begin() + plane + from, slots.begin() + plane + to, 1.0f);
      std::fill(slots.begin() + 2 * plane + from, slots.begin() + 2 * plane + to, 0.0f);
      std::fill(slots.begin() + 3 * plane + from, slots.begin() + 3 * plane + to, 0.0f);
      return;
    }
    for (size_t n = from; n < to; ++n) {
      float* p = &slots[n * 4];
      p[0] = kMissing, p[1] = 1.0f, p[2] = p[3] = 0.0f;
    }
  }
  void reset_positions(size_t from, size_t to) {
    if (slot == 1) std::fill(slots.begin() + from, slots.begin() + to, kMissing);
    else
      for (size_t n = from; n < to; ++n) slots[n * 4] = kMissing;
  }
  // Lanes 1-3 of a slot not stored are read only with weight 0 (a weight of it makes the sample's
  // position negative: not composited), so when the fetches write them (`shaded`) a line's clear resets
  // only the positions; stale finite values times 0 add nothing. Unshaded fetches never write them and
  // read the reset 1, 0, 0, so a call of the other kind resets every slot first (each composite_impl
  // instantiation has its own buffers, so only a shaded encoding without shading tables would be one).
  bool stale_lanes = false;  // lanes 1-3 hold values of a shaded fetch
  void size_for(int width, bool shaded, bool planes) {  // every position reset; lanes 1-3 as `shaded` needs
    if (plane == size_t(width) + 10 && (slot == 1) == planes && (shaded || !stale_lanes)) return;
    plane = size_t(width) + 10;
    slot = planes ? 1 : 4, lane = planes ? plane : 1;
    slots.assign(plane * 4, 0.0f);
    reset_slots(0, plane);
    stale_lanes = false;
  }
  void clear() {
    if (stale_lanes)
      for (const Span& s : written) reset_positions(size_t(s.begin), size_t(s.end));
    else
      for (const Span& s : written) reset_slots(size_t(s.begin), size_t(s.end));
    written.clear();
    pixels.clear();
    j = std::numeric_limits<int>::min();
  }
};

// 64 bits of a row's open bits from bit p on (bits_at); null: none open.
inline uint64_t open_bits(const uint64_t* w, int p) { return w ? bits_at(w, p) : 0; }
// Bit p alone (0 or 1); null: 0.
inline uint64_t open_bit(const uint64_t* w, int p) { return w ? (w[p >> 6] >> (p & 63)) & 1u : 0u; }

// Fetches line (j, k) into `out` (reset): the slots pixels open in row o0 or o1 (null: none) read.
template <class Voxel>
void fetch_line(const RleVolume<Voxel>& rle, int j, int k, const PostTables& t, int io, int u_lo, int width,
                const uint64_t* o0, const uint64_t* o1, const float* mag, PostLine* out) {
  out->j = j;
  if (!rle.has_line(j, k)) return;
  const size_t li = rle.line_index(j, k);
  const int slot_of_i = io - u_lo + 1;  // slot = i + slot_of_i, slots [0, width]
  const float* const dirs = mag ? normal_directions() : nullptr;  // once per line, not per sample
  if constexpr (std::is_same_v<Voxel, VoxelShaded>) out->stale_lanes |= t.shade != nullptr;
  // Held in locals: the stores into the slots could alias the members, which the loop would then reload per slot.
  float* const slots = out->slots.data();
  const size_t slot = out->slot, P = out->lane;
  const float* const position = t.position.data();
  const float* const shade = t.shade;
  for (uint32_t n = rle.line_runs[li]; n < rle.line_runs[li + 1]; ++n) {
    const Run& r = rle.runs[n];
    const int i0 = std::max(r.begin, -slot_of_i), i1 = std::min(r.end, width + 1 - slot_of_i);
    if (i0 >= i1) continue;
    const int s0 = i0 + slot_of_i, s1 = i1 + slot_of_i;
    const Voxel* vx = rle.voxels.data() + r.data + (i0 - r.begin) - s0;  // voxel of slot s: vx[s]
    const float* mg = mag ? mag + (vx - rle.voxels.data()) : nullptr;    // its magnitude: mg[s]
    int first = INT_MAX, last = -1;  // the first and last slot stored
    for (int p = s0; p < s1; p += 64) {
      // Slot s feeds pixels s - 1 and s: needed while one of them is open in a row the line serves.
      const uint64_t open = open_bits(o0, p) | open_bits(o1, p);  // pixels p .. p + 63
      // Pixels p - 1 .. p + 62: open shifted up a bit, pixel p - 1's bit below (none before pixel 0).
      uint64_t need = open | (open << 1) | (p > 0 ? open_bit(o0, p - 1) | open_bit(o1, p - 1) : 0u);
      if (s1 - p < 64) need &= (uint64_t(1) << (s1 - p)) - 1;
      for (; need; need &= need - 1) {
        const int s = p + __builtin_ctzll(need);
        const float pos = position[vx[s].cls];
        if (pos < 0) continue;  // a gap inside the run: not stored
        first = std::min(first, s), last = s;
        float* dst = slots + size_t(s) * slot;
        dst[0] = pos;
        if constexpr (std::is_same_v<Voxel, VoxelShaded>) {
          if (shade) {
            if (mg) {  // the gradient m n (its code's direction n, its magnitude m), blended as a vector
              const float m = mg[s];
              const float* n = dirs + size_t(vx[s].normal) * 3;
              dst[P] = gradient_precision(m * n[0]), dst[2 * P] = gradient_precision(m * n[1]),
              dst[3 * P] = gradient_precision(m * n[2]);
            } else {
              dst[P] = shade[size_t(vx[s].normal) * 2], dst[2 * P] = shade[size_t(vx[s].normal) * 2 + 1];
            }
          }
        }
      }
    }
    // Nothing stored (behind opaque pixels in both rows, or gaps only): nothing to reset and no pixel to visit.
    // Otherwise the slots written, [first, last], are the ones the line's clear resets (the others still hold
    // the reset values), and the pixels to visit are those reading one of them: a pixel composites only when
    // each tap of non-zero weight is stored, so one reading no stored slot of either line stays as it is.
    if (last < 0) continue;
    if (!out->written.empty() && out->written.back().end >= first) out->written.back().end = last + 1;
    else out->written.push({first, last + 1});
    // Pixel x reads slots x and x + 1.
    const int b = std::max(first - 1, 0), e = std::min(last + 1, width);
    if (b >= e) continue;
    if (!out->pixels.empty() && out->pixels.back().end >= b) out->pixels.back().end = std::max(out->pixels.back().end, e);
    else out->pixels.push({b, e});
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

// PostTables::direct's lighting of gradient (x, y, z); unlit (1, 0) when it is zero. composite_block8
// computes the same steps in 8 lanes.
inline void shade_direct(const PostTables& t, float x, float y, float z, float* d, float* sp) {
  const float len2 = x * x + y * y + z * z;
  if (!(len2 > 0.0f) || !(len2 < std::numeric_limits<float>::infinity())) {
    *d = 1.0f, *sp = 0.0f;
    return;
  }
  const float inv = 1.0f / std::sqrt(len2);
  float diffuse = t.ambient, specular = 0.0f;
  for (const PostTables::Light& l : t.lights) {
    diffuse += l.kd * (std::fabs(x * l.l[0] + y * l.l[1] + z * l.l[2]) * inv);
    float base = std::fabs(x * l.h[0] + y * l.h[1] + z * l.h[2]) * inv, power = 1.0f;
    for (unsigned n = t.power; n; n >>= 1) {
      if (n & 1) power *= base;
      base *= base;
    }
    specular += l.ks * power;
  }
  *d = diffuse, *sp = specular;
}

// A slot's 4 lanes (a: its position; P: the lane stride of planes).
template <bool Planes>
inline v4 slot_lanes(const float* a, size_t P) {
  if constexpr (Planes) return v4{a[0], a[P], a[2 * P], a[3 * P]};
  else return load_sample<4>(a);
}

// I += (1 - I_alpha) S, the lit sample S under pixel px.
template <int C>
inline void put_under(float* px, sample_t<C> lit) {
  const sample_t<C> acc = load_sample<C>(px);
  store_sample<C>(px, (1.0f - acc[C - 1]) * lit + acc);
}

// One pixel: the sample of taps A[x], A[x+1], B[x], B[x+1] (a, b: slot x of the lines, in either layout;
// P the lane stride of planes), classified, lit and put under I. Returns whether a visible sample was
// composited. Every caller evaluates this same expression (composite_block8 the same per lane, in 8 lanes).
template <int C, bool Magnitudes, bool Planes>
inline bool composite_pixel(float* px, const float* a, const float* b, size_t P, const float w[4],
                            const PostTables& t) {
  constexpr size_t next = Planes ? 1 : 4;  // the slot after
  const v4 al = slot_lanes<Planes>(a, P), ar = slot_lanes<Planes>(a + next, P), bl = slot_lanes<Planes>(b, P),
           br = slot_lanes<Planes>(b + next, P);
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
    if (t.direct) shade_direct(t, s[1], s[2], s[3], &diffuse, &specular);
    else shade_bilinear(t.shade, s[1], s[2], s[3], &diffuse, &specular);
  }
  sample_t<C> lit = e * diffuse + specular * alpha;  // colour * alpha * diffuse + alpha * specular (interpolated)
  lit[C - 1] = alpha;
  put_under<C>(px, lit);
  return true;
}

#if defined(__AVX2__) && defined(__FMA__)
constexpr bool kBlock8 = true;

// The 4 floats at base + at[l] of each lane l, as 4 vectors of 8 lanes (float c of lane l in out[c][l]):
// 128-bit loads and a transpose, cheaper than 4 gathers.
inline void load_transposed(const float* base, const int32_t at[8], __m256 out[4]) {
  __m256 r[4];
  for (int l = 0; l < 4; ++l)
    r[l] = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(base + at[l])), _mm_loadu_ps(base + at[l + 4]), 1);
  const __m256 t0 = _mm256_unpacklo_ps(r[0], r[1]), t1 = _mm256_unpackhi_ps(r[0], r[1]);
  const __m256 t2 = _mm256_unpacklo_ps(r[2], r[3]), t3 = _mm256_unpackhi_ps(r[2], r[3]);
  out[0] = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(1, 0, 1, 0));
  out[1] = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(3, 2, 3, 2));
  out[2] = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(1, 0, 1, 0));
  out[3] = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(3, 2, 3, 2));
}

// Pixels x + l (bit l of `closed`, l < 8) of a row closed in its open bits: they reached early termination.
inline void close_pixels(uint64_t* open, int x, uint32_t closed) {
  if (!closed) return;
  const int word = x >> 6, bit = x & 63;
  open[word] &= ~(uint64_t(closed) << bit);
  if (bit > 56) open[word + 1] &= ~(uint64_t(closed) >> (64 - bit));
}

// put_under<4> of 8 samples (channel c of pixel x + l in lane l of c_) under pixels x .. x + 7 of a row
// (`width` pixels), for the lanes set in `visible`; the others keep their values. The pixels' 32 floats are
// taken as 4 pairs, each blended by the same fma as put_under and written back whole (a pair past the row's
// end: its first pixel alone); masked stores are slow on this host's Zen 3. Pixels that reach `ert` are
// closed in `open`, in one mask, without a branch per lane.
// Inlined: out of line (as GCC left it once composite_grey8 joined the file) its call spilled the caller's
// vectors, about 3% of the post frame.
SW_INLINE inline void put_under8(float* row, int x, int width, int visible, __m256 r, __m256 g, __m256 b, __m256 a,
                                 float ert, uint64_t* open) {
  // Channel-major to pixel-major: q[p] holds pixels 2p, 2p + 1 ({r, g, b, a} each).
  const __m256 t0 = _mm256_unpacklo_ps(r, g), t1 = _mm256_unpackhi_ps(r, g);
  const __m256 t2 = _mm256_unpacklo_ps(b, a), t3 = _mm256_unpackhi_ps(b, a);
  const __m256 u0 = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(1, 0, 1, 0)), u1 = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(3, 2, 3, 2));
  const __m256 u2 = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(1, 0, 1, 0)), u3 = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(3, 2, 3, 2));
  const __m256 q[4] = {_mm256_permute2f128_ps(u0, u1, 0x20), _mm256_permute2f128_ps(u2, u3, 0x20),
                       _mm256_permute2f128_ps(u0, u1, 0x31), _mm256_permute2f128_ps(u2, u3, 0x31)};
  const __m256 one = _mm256_set1_ps(1.0f), ertv = _mm256_set1_ps(ert);
  uint32_t closed = 0;
  float* const base = row + size_t(x) * 4;
  for (int p = 0; p < 4; ++p) {
    const uint32_t two = uint32_t(visible >> (2 * p)) & 3u;
    if (!two) continue;
    float* pix = base + 8 * p;
    uint32_t ge;
    if (x + 2 * p + 2 <= width) {
      const __m256 m = _mm256_castsi256_ps(_mm256_setr_epi32(-int(two & 1), -int(two & 1), -int(two & 1), -int(two & 1),
                                                             -int(two >> 1), -int(two >> 1), -int(two >> 1), -int(two >> 1)));
      const __m256 acc = _mm256_loadu_ps(pix);
      const __m256 res = _mm256_fmadd_ps(_mm256_sub_ps(one, _mm256_permute_ps(acc, _MM_SHUFFLE(3, 3, 3, 3))), q[p], acc);
      _mm256_storeu_ps(pix, _mm256_blendv_ps(acc, res, m));
      ge = uint32_t(_mm256_movemask_ps(_mm256_cmp_ps(res, ertv, _CMP_GE_OQ)));
    } else {  // pixel x + 2p is the row's last: it alone (two is 1)
      const __m128 acc = _mm_loadu_ps(pix);
      const __m128 res = _mm_fmadd_ps(_mm_sub_ps(_mm256_castps256_ps128(one), _mm_permute_ps(acc, _MM_SHUFFLE(3, 3, 3, 3))),
                                      _mm256_castps256_ps128(q[p]), acc);
      _mm_storeu_ps(pix, res);
      ge = uint32_t(_mm_movemask_ps(_mm_cmp_ps(res, _mm256_castps256_ps128(ertv), _CMP_GE_OQ)));
    }
    closed |= (((ge >> 3) & 1u) | ((ge >> 6) & 2u)) << (2 * p);
  }
  close_pixels(open, x, closed & uint32_t(visible));
}

// Lane c of the sample sums of 8 neighbouring pixels, as composite_pixel's s: taps A[l], A[l + 1], B[l], B[l + 1]
// of lane l at a and b (c's plane), weights w0..w3 (broadcast), in composite_pixel's order.
inline __m256 tap_sums(const float* a, const float* b, __m256 w0, __m256 w1, __m256 w2, __m256 w3) {
  __m256 s = _mm256_mul_ps(w0, _mm256_loadu_ps(a));
  s = _mm256_fmadd_ps(w1, _mm256_loadu_ps(a + 1), s);
  s = _mm256_fmadd_ps(w2, _mm256_loadu_ps(b), s);
  return _mm256_fmadd_ps(w3, _mm256_loadu_ps(b + 1), s);
}
// The same from planes of halves (PostRecords' gradients), each widened exactly.
inline __m256 load8(const _Float16* p) { return _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(p))); }
inline __m256 tap_sums(const _Float16* a, const _Float16* b, __m256 w0, __m256 w1, __m256 w2, __m256 w3) {
  __m256 s = _mm256_mul_ps(w0, load8(a));
  s = _mm256_fmadd_ps(w1, load8(a + 1), s);
  s = _mm256_fmadd_ps(w2, load8(b), s);
  return _mm256_fmadd_ps(w3, load8(b + 1), s);
}

// A block's lanes with every tap of weight stored (set in `lanes` and s0 >= 0: *valid), and for each its position
// on the entries' axis as composite_pixel takes it: entry i below it (at[l] = C i, the entry's first float) and
// the fraction f past it. Invalid lanes read entry 0. False when no lane is valid.
template <int C>
inline bool block_entries(uint32_t lanes, __m256 s0, const PostTables& t, __m256* valid, __m256* f, int32_t at[8]) {
  const __m256i bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
  const __m256 in = _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(int(lanes)), bit), bit));
  *valid = _mm256_and_ps(in, _mm256_cmp_ps(s0, _mm256_setzero_ps(), _CMP_GE_OQ));
  if (_mm256_movemask_ps(*valid) == 0) return false;
  const __m256 p = _mm256_and_ps(*valid, _mm256_min_ps(_mm256_mul_ps(s0, _mm256_set1_ps(t.scale)),
                                                       _mm256_set1_ps(float(t.count - 1))));
  const __m256i i = _mm256_cvttps_epi32(p);
  *f = _mm256_sub_ps(p, _mm256_cvtepi32_ps(i));
  _mm256_store_si256(reinterpret_cast<__m256i*>(at), _mm256_slli_epi32(i, C == 4 ? 2 : 1));
  return true;
}

// composite_pixel<4, true> for pixels x .. x + 7 of a row, lane by lane the same steps (the classification
// and the lighting in 8 lanes, the tables read by 128-bit loads, then each visible lane put under its pixel):
// lanes whose bit is set in `lanes` (open and inside the span). Invalid lanes read no table (their indices
// are taken as 0). Pixels that reach `ert` are closed in `open`. Returns the lanes composited (bit l: pixel x + l).
// `lane(c)`: the sums sum w_t tap_t of lane c (0 position, 1-3 the gradient) of the 8 pixels (tap_sums).
template <class Sums>
inline uint32_t composite_block8(float* row, int x, int width, uint32_t lanes, const Sums& lane, const PostTables& t,
                                 float ert, uint64_t* open) {
  const __m256 zero = _mm256_setzero_ps(), one = _mm256_set1_ps(1.0f);
  __m256 valid, f;
  alignas(32) int32_t at[8];
  if (!block_entries<4>(lanes, lane(0), t, &valid, &f, at)) return 0;
  __m256 lo[4], hi[4];
  load_transposed(t.entry.data(), at, lo);
  load_transposed(t.entry.data() + 4, at, hi);
  auto entry = [&](int ch) { return _mm256_fmadd_ps(_mm256_sub_ps(hi[ch], lo[ch]), f, lo[ch]); };  // (e1 - e0) f + e0
  const __m256 alpha = entry(3);
  valid = _mm256_and_ps(valid, _mm256_cmp_ps(alpha, zero, _CMP_GT_OQ));
  const int visible = _mm256_movemask_ps(valid);
  if (visible == 0) return 0;
  const __m256 gx = lane(1), gy = lane(2), gz = lane(3);
  if (t.direct) {  // shade_direct in 8 lanes
    const __m256 len2 = _mm256_fmadd_ps(gz, gz, _mm256_fmadd_ps(gy, gy, _mm256_mul_ps(gx, gx)));
    const __m256 lit_ok = _mm256_and_ps(_mm256_cmp_ps(len2, zero, _CMP_GT_OQ),
                                        _mm256_cmp_ps(len2, _mm256_set1_ps(std::numeric_limits<float>::infinity()), _CMP_LT_OQ));
    const __m256 inv = _mm256_div_ps(one, _mm256_sqrt_ps(_mm256_blendv_ps(one, len2, lit_ok)));
    const __m256 sign = _mm256_set1_ps(-0.0f);
    __m256 diffuse = _mm256_set1_ps(t.ambient), specular = zero;
    for (const PostTables::Light& l : t.lights) {
      auto dot = [&](const float* v) {
        const __m256 d = _mm256_fmadd_ps(gz, _mm256_set1_ps(v[2]), _mm256_fmadd_ps(gy, _mm256_set1_ps(v[1]), _mm256_mul_ps(gx, _mm256_set1_ps(v[0]))));
        return _mm256_mul_ps(_mm256_andnot_ps(sign, d), inv);
      };
      diffuse = _mm256_fmadd_ps(_mm256_set1_ps(l.kd), dot(l.l), diffuse);
      __m256 base = dot(l.h), power = one;
      for (unsigned n = t.power; n; n >>= 1) {
        if (n & 1) power = _mm256_mul_ps(power, base);
        base = _mm256_mul_ps(base, base);
      }
      specular = _mm256_fmadd_ps(_mm256_set1_ps(l.ks), power, specular);
    }
    diffuse = _mm256_blendv_ps(one, diffuse, lit_ok), specular = _mm256_and_ps(lit_ok, specular);
    const __m256 sa_ = _mm256_mul_ps(specular, alpha);
    put_under8(row, x, width, visible, _mm256_fmadd_ps(entry(0), diffuse, sa_), _mm256_fmadd_ps(entry(1), diffuse, sa_),
               _mm256_fmadd_ps(entry(2), diffuse, sa_), alpha, ert, open);
    return uint32_t(visible);
  }
  // shade_bilinear in 8 lanes.
  const __m256 sign = _mm256_set1_ps(-0.0f);
  auto fabs8 = [&](__m256 v) { return _mm256_andnot_ps(sign, v); };
  const __m256 l1 = _mm256_add_ps(_mm256_add_ps(fabs8(gx), fabs8(gy)), fabs8(gz));
  const __m256 lit_ok = _mm256_and_ps(_mm256_cmp_ps(l1, zero, _CMP_GT_OQ),
                                      _mm256_cmp_ps(l1, _mm256_set1_ps(3e38f), _CMP_LT_OQ));
  const __m256 l1s = _mm256_blendv_ps(one, l1, lit_ok);  // unlit lanes: any finite direction
  __m256 px = _mm256_and_ps(lit_ok, _mm256_div_ps(gx, l1s)), py = _mm256_and_ps(lit_ok, _mm256_div_ps(gy, l1s));
  {
    const __m256 neg = _mm256_and_ps(lit_ok, _mm256_cmp_ps(gz, zero, _CMP_LT_OQ));
    auto sgn = [&](__m256 v) { return _mm256_blendv_ps(one, _mm256_set1_ps(-1.0f), _mm256_cmp_ps(v, zero, _CMP_LT_OQ)); };
    const __m256 ox = _mm256_mul_ps(_mm256_sub_ps(one, fabs8(py)), sgn(px));
    const __m256 oy = _mm256_mul_ps(_mm256_sub_ps(one, fabs8(px)), sgn(py));
    px = _mm256_blendv_ps(px, ox, neg), py = _mm256_blendv_ps(py, oy, neg);
  }
  constexpr int last = (1 << kNormalBits) - 1;
  const __m256 half = _mm256_set1_ps(0.5f * float(last)), lastf = _mm256_set1_ps(float(last));
  auto grid = [&](__m256 v) { return _mm256_max_ps(_mm256_min_ps(_mm256_mul_ps(_mm256_add_ps(v, one), half), lastf), zero); };
  const __m256 gxg = grid(px), gyg = grid(py);
  const __m256i x0 = _mm256_min_epi32(_mm256_cvttps_epi32(gxg), _mm256_set1_epi32(last - 1));
  const __m256i y0 = _mm256_min_epi32(_mm256_cvttps_epi32(gyg), _mm256_set1_epi32(last - 1));
  const __m256 fx = _mm256_sub_ps(gxg, _mm256_cvtepi32_ps(x0)), fy = _mm256_sub_ps(gyg, _mm256_cvtepi32_ps(y0));
  _mm256_store_si256(reinterpret_cast<__m256i*>(at),
                     _mm256_slli_epi32(_mm256_or_si256(_mm256_slli_epi32(y0, kNormalBits), x0), 1));
  const float* S = t.shade;
  __m256 q0[4], q1[4];  // codes (x0, y0), (x0 + 1, y0): d, s, d, s; q1 the same at y0 + 1
  load_transposed(S, at, q0);
  load_transposed(S + (2 << kNormalBits), at, q1);
  const __m256 gxm = _mm256_sub_ps(one, fx), gym = _mm256_sub_ps(one, fy);
  const __m256 w00 = _mm256_mul_ps(gxm, gym), w01 = _mm256_mul_ps(fx, gym), w10 = _mm256_mul_ps(gxm, fy),
               w11 = _mm256_mul_ps(fx, fy);
  auto term = [&](int o) {  // w00 r0[o] + w01 r0[o + 2] + w10 r1[o] + w11 r1[o + 2]
    __m256 v = _mm256_mul_ps(w00, q0[o]);
    v = _mm256_fmadd_ps(w01, q0[o + 2], v);
    v = _mm256_fmadd_ps(w10, q1[o], v);
    return _mm256_fmadd_ps(w11, q1[o + 2], v);
  };
  const __m256 diffuse = _mm256_blendv_ps(_mm256_set1_ps(S[size_t(kNoNormal) * 2]), term(0), lit_ok);
  const __m256 specular = _mm256_blendv_ps(_mm256_set1_ps(S[size_t(kNoNormal) * 2 + 1]), term(1), lit_ok);
  const __m256 sa_ = _mm256_mul_ps(specular, alpha);
  put_under8(row, x, width, visible, _mm256_fmadd_ps(entry(0), diffuse, sa_), _mm256_fmadd_ps(entry(1), diffuse, sa_),
             _mm256_fmadd_ps(entry(2), diffuse, sa_), alpha, ert, open);
  return uint32_t(visible);
}
// composite_pixel<2, false> for pixels x .. x + 7 of a row (grey, unlit: the sample's entry {L a, a} at its
// position s0, the colour times `d`, the unit shading lanes' sum of the slots it stands for), lane by lane the
// same steps: lanes whose bit is set in `lanes`. Pixels that reach `ert` are closed in `open`. Returns the lanes
// composited (bit l: pixel x + l).
inline uint32_t composite_grey8(float* row, int x, int width, uint32_t lanes, __m256 s0, __m256 d, const PostTables& t,
                                float ert, uint64_t* open) {
  const __m256 zero = _mm256_setzero_ps(), one = _mm256_set1_ps(1.0f);
  __m256 valid, f;
  alignas(32) int32_t at[8];
  if (!block_entries<2>(lanes, s0, t, &valid, &f, at)) return 0;
  __m256 e[4];  // L_i, a_i, L_i+1, a_i+1: entries i and i + 1 are 4 floats in a row
  load_transposed(t.entry.data(), at, e);
  const __m256 alpha = _mm256_fmadd_ps(_mm256_sub_ps(e[3], e[1]), f, e[1]);  // (e1 - e0) f + e0
  valid = _mm256_and_ps(valid, _mm256_cmp_ps(alpha, zero, _CMP_GT_OQ));
  const uint32_t visible = uint32_t(_mm256_movemask_ps(valid));
  if (visible == 0) return 0;
  const __m256 lum = _mm256_mul_ps(_mm256_fmadd_ps(_mm256_sub_ps(e[2], e[0]), f, e[0]), d);
  // Pixel-major: h[0] pixels 0-3, h[1] pixels 4-7 ({L, a} each), under I by fma(1 - I_a, S, I).
  const __m256 q0 = _mm256_unpacklo_ps(lum, alpha), q1 = _mm256_unpackhi_ps(lum, alpha);
  const __m256 h[2] = {_mm256_permute2f128_ps(q0, q1, 0x20), _mm256_permute2f128_ps(q0, q1, 0x31)};
  uint32_t closed = 0;
  float* const base = row + size_t(x) * 2;
  if (x + 8 <= width) {
    const __m256i vis = _mm256_set1_epi32(int(visible));
    for (int half = 0; half < 2; ++half) {
      const int b0 = 4 * half;
      const __m256i bits = _mm256_setr_epi32(1 << b0, 1 << b0, 2 << b0, 2 << b0, 4 << b0, 4 << b0, 8 << b0, 8 << b0);
      const __m256 m = _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_and_si256(vis, bits), bits));
      float* const px = base + 8 * half;
      const __m256 acc = _mm256_loadu_ps(px);
      const __m256 res = _mm256_fmadd_ps(_mm256_sub_ps(one, _mm256_movehdup_ps(acc)), h[half], acc);
      _mm256_storeu_ps(px, _mm256_blendv_ps(acc, res, m));
      const uint32_t ge = uint32_t(_mm256_movemask_ps(_mm256_cmp_ps(res, _mm256_set1_ps(ert), _CMP_GE_OQ)));
      closed |= (((ge >> 1) & 1u) | ((ge >> 2) & 2u) | ((ge >> 3) & 4u) | ((ge >> 4) & 8u)) << b0;  // alphas: odd lanes
    }
  } else {  // the row's last pixels: one at a time, the same fma
    alignas(32) float s[16];
    _mm256_store_ps(s, h[0]);
    _mm256_store_ps(s + 8, h[1]);
    for (uint32_t v = visible; v; v &= v - 1) {
      const int l = __builtin_ctz(v);
      float* const px = base + 2 * l;
      const float keep = 1.0f - px[1];
      px[0] = std::fma(keep, s[2 * l], px[0]), px[1] = std::fma(keep, s[2 * l + 1], px[1]);
      if (px[1] >= ert) closed |= 1u << l;
    }
  }
  close_pixels(open, x, closed & visible);
  return visible;
}

// Rows straight from the runs (PostRecords): per slice and row, the runs of the row's lines B (v - jo) and A
// (v - jo - 1, when fv > 0) are walked together, and each stretch of pixels whose taps of non-zero weight lie in
// one run of each line takes its open pixels 8 at a time through composite_block8, the taps read from the
// records' planes at the runs' record offsets. Pixel x's taps are voxels x - soi (left, weight fu) and
// x + 1 - soi (right), so a run of voxels [b, e) holds both for x in [b + soi, e + soi - 1), and the right one
// alone from b + soi - 1 (when fu = 0, the left tap has no weight). A pixel outside every such stretch has a tap
// of weight missing, which the slot loop finds as a negative position: transparent (post_classification.h).
// Inside one, a gap record's position is the missing mark as well. So each pixel gets the sums, in the same
// order, of the same taps, as from the fetched slots: the same pixels, without the fetch, its slots and spans.
//
// A slice is two passes: the blocks (row, first pixel, open lanes, the two lines' record offsets) are listed
// first, each block's records prefetched as it is listed, and then composited. A pixel is in one block of a
// slice at most, so the order changes nothing; the records' loads, a frame's cache misses (a slice's
// surface blocks read records all over the slice), then overlap instead of each block waiting for its own.
struct RecordBlock {
  int32_t y, x;      // local row, first pixel
  uint32_t lanes;    // bit l: pixel x + l open in the stretch
  ptrdiff_t oa, ob;  // records of pixel x's left taps in lines A and B, less x
};

// Lit: colour with the gradients' magnitudes (composite_block8); otherwise grey and unlit (composite_grey8).
template <class Voxel, bool Lit>
void composite_records(const RleVolume<Voxel>& rle, const PostRecords& rec, const ViewFactorization& f,
                       const PostTables& t, float ert, int k_begin, int k_end, IntermediateImage& img,
                       CompositeStats* stats) {
  const FlushSubnormals flush;
  const int width = img.width;
  const int u_lo = img.u0, v_lo = img.v0, v_hi = img.v0 + img.height;
  if (width <= 0 || img.height <= 0) return;
  RowSpans* const written = stats ? stats->written : nullptr;
  const float* const position = rec.positions();
  const _Float16* const gradient[3] = {Lit ? rec.gradients(0) : nullptr, Lit ? rec.gradients(1) : nullptr,
                                       Lit ? rec.gradients(2) : nullptr};
  const Run* const runs = rle.runs.data();
  thread_local std::vector<RecordBlock> blocks;  // a slice's (capacity kept across calls)
  uint64_t composited = 0, skipped = 0;
  for_each_slice(rle, f, k_begin, k_end,
                 [&](int k, const ViewFactorization::Shift& sh, const float w[4]) SW_INLINE {
    const float fu = sh.fu, fv = sh.fv;
    const bool uses_a = fv > 0 && (w[0] != 0.0f || w[1] != 0.0f);  // line A has a tap of weight
    const int soi = sh.io - u_lo + 1, lead = fu > 0 ? 0 : 1;
    const int row_lo = std::max(v_lo, rle.j_begin + sh.jo);
    const int row_hi = std::min(v_hi, rle.j_end + sh.jo + (fv > 0 ? 1 : 0));
    // Line j's runs [*r0, *r1) (empty when it is not stored).
    auto line_runs = [&](int j, const Run** r0, const Run** r1) {
      *r0 = *r1 = runs;
      if (!rle.has_line(j, k)) return;
      const size_t li = rle.line_index(j, k);
      *r0 = runs + rle.line_runs[li], *r1 = runs + rle.line_runs[li + 1];
    };
    // Pass 1: the slice's blocks, their records prefetched.
    blocks.clear();
    for (int v = row_lo; v < row_hi; ++v) {
      const Run *b, *b_end, *a = nullptr, *a_end = nullptr;
      line_runs(v - sh.jo, &b, &b_end);
      if (b == b_end) continue;
      if (uses_a) {
        line_runs(v - sh.jo - 1, &a, &a_end);
        if (a == a_end) continue;
      }
      const int y = v - v_lo;
      const uint64_t* const open = img.open_row(y);
      int x_lo = b->begin + soi - lead, x_hi = b_end[-1].end + soi - 1;  // the pixels any stretch can hold
      if (uses_a) x_lo = std::max(x_lo, a->begin + soi - lead), x_hi = std::min(x_hi, a_end[-1].end + soi - 1);
      x_lo = std::max(x_lo, 0), x_hi = std::min(x_hi, width);
      if (x_lo >= x_hi) continue;
      if (next_set_bit(open, x_lo) >= x_hi) {
        if (next_set_bit(open, 0) >= width) skipped += uint64_t(width);
        continue;
      }
      // From open pixel to open pixel: the runs of each line whose pixels end past x; x in both runs' pixels
      // starts a stretch to the nearer end (its open pixels 8 from each first one, a block in one word), else x
      // moves to the next open pixel where both runs hold it. Runs and stretches with no open pixel cost no
      // more than the cursors passing them.
      for (int x = next_set_bit(open, x_lo); x < x_hi;) {
        while (b != b_end && b->end + soi - 1 <= x) ++b;
        if (uses_a)
          while (a != a_end && a->end + soi - 1 <= x) ++a;
        if (b == b_end || (uses_a && a == a_end)) break;
        int s0 = b->begin + soi - lead, s1 = b->end + soi - 1;
        if (uses_a) s0 = std::max(s0, a->begin + soi - lead), s1 = std::min(s1, a->end + soi - 1);
        s1 = std::min(s1, width);
        if (x < s0) {
          if (s0 >= x_hi) break;  // (and the scan stays inside the row: x_hi <= width, its sentinel)
          x = next_set_bit(open, s0);
          continue;
        }
        // Records of pixel x's left taps: run.data + (x - soi - run.begin); line A's are B's when A has no weight.
        const ptrdiff_t ob = ptrdiff_t(b->data) - soi - b->begin;
        const ptrdiff_t oa = uses_a ? ptrdiff_t(a->data) - soi - a->begin : ob;
        for (int wd = x >> 6; wd <= (s1 - 1) >> 6; ++wd) {
          uint64_t todo = open[wd];
          if (wd == x >> 6) todo &= ~uint64_t(0) << (x & 63);
          if (wd == (s1 - 1) >> 6) todo &= ~uint64_t(0) >> (63 - ((s1 - 1) & 63));
          while (todo) {
            const int bit = __builtin_ctzll(todo);
            const uint32_t lanes = uint32_t(todo >> bit) & 0xffu;
            todo &= bit > 56 ? 0 : ~(uint64_t(0xff) << bit);
            const int px = 64 * wd + bit;
            blocks.push_back({y, px, lanes, oa, ob});
            _mm_prefetch(reinterpret_cast<const char*>(position + ob + px), _MM_HINT_T0);
            _mm_prefetch(reinterpret_cast<const char*>(position + oa + px), _MM_HINT_T0);
            if constexpr (Lit)
              for (const _Float16* g : gradient) {
                _mm_prefetch(reinterpret_cast<const char*>(g + ob + px), _MM_HINT_T0);
                _mm_prefetch(reinterpret_cast<const char*>(g + oa + px), _MM_HINT_T0);
              }
          }
        }
        x = next_set_bit(open, s1);
      }
    }
    // Pass 2: the blocks, in the order listed.
    const __m256 w0 = _mm256_set1_ps(w[0]), w1 = _mm256_set1_ps(w[1]), w2 = _mm256_set1_ps(w[2]),
                 w3 = _mm256_set1_ps(w[3]);
    // Unlit: the slots' unit diffuse lanes summed with the weights, as composite_pixel's s[1].
    const __m256 unlit = _mm256_set1_ps(((w[0] + w[1]) + w[2]) + w[3]);
    for (const RecordBlock& blk : blocks) {
      const int x = blk.x;
      auto sums = [&](int c) {
        return c == 0 ? tap_sums(position + blk.oa + x, position + blk.ob + x, w0, w1, w2, w3)
                      : tap_sums(gradient[c - 1] + blk.oa + x, gradient[c - 1] + blk.ob + x, w0, w1, w2, w3);
      };
      uint32_t visible;
      if constexpr (Lit)
        visible = composite_block8(img.row(blk.y), x, width, blk.lanes, sums, t, ert, img.open_row(blk.y));
      else
        visible = composite_grey8(img.row(blk.y), x, width, blk.lanes, sums(0), unlit, t, ert, img.open_row(blk.y));
      if (visible) {
        composited += uint64_t(__builtin_popcount(visible));
        if (written)
          written->lo[size_t(blk.y)] = std::min(written->lo[size_t(blk.y)], x + __builtin_ctz(visible)),
          written->hi[size_t(blk.y)] = std::max(written->hi[size_t(blk.y)], x + 32 - __builtin_clz(visible));
      }
    }
  });
  if (stats) {
    stats->voxels_composited += composited;
    stats->direct_composited += composited;
    stats->opaque_skipped += skipped;
  }
}
#else
constexpr bool kBlock8 = false;
#endif

template <class Voxel, int C, bool Magnitudes>
void composite_impl(const RleVolume<Voxel>& rle, const ViewFactorization& f, const PostTables& t, float ert,
                    int k_begin, int k_end, IntermediateImage& img, CompositeStats* stats, const float* mag) {
  const FlushSubnormals flush;
  const int width = img.width;
  const int u_lo = img.u0, v_lo = img.v0, v_hi = img.v0 + img.height;
  if (width <= 0 || img.height <= 0) return;
  thread_local PostLine lines[2];
  constexpr bool block8 = kBlock8 && C == 4 && Magnitudes;  // planes for it, a slot's lanes together otherwise
  for (PostLine& l : lines) {
    l.clear();
    l.size_for(width, std::is_same_v<Voxel, VoxelShaded> && t.shade, block8);
  }
  const size_t P = lines[0].lane, S = lines[0].slot;
  uint64_t composited = 0, skipped = 0;
  RowSpans* const written = stats ? stats->written : nullptr;  // grown to every pixel composited (CompositeStats)
  SpanList spans;  // a row's
  for_each_slice(rle, f, k_begin, k_end,
                 [&](int k, const ViewFactorization::Shift& sh, const float w[4]) SW_INLINE {
    const int io = sh.io, jo = sh.jo;
    const float fv = sh.fv;
    // A pixel composites only when each tap of non-zero weight is stored: with weight on line A (B), one of its
    // two taps there is stored, so the pixel is in that line's pixel spans. Rows and pixels outside them are
    // not visited (and a row none can reach fetches neither line).
    const bool need_a = fv > 0 && (w[0] != 0.0f || w[1] != 0.0f), need_b = w[2] != 0.0f || w[3] != 0.0f;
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
    int reach_j = INT_MIN, reach_lo = INT_MAX, reach_hi = INT_MIN;  // reach's last line
    for (int v = row_lo; v < row_hi; ++v) {
      const int y = v - v_lo;
      uint64_t* open = img.open_row(y);
      if (first_open(img, y, 0) >= width) {
        skipped += width;
        continue;
      }
      // The pixels the two lines' runs reach (a run of voxels [b, e): slots [b + soi, e + soi), pixels from one
      // before): with none of them open, the fetches would find nothing to fetch (fetch_line's need is 0) and
      // the row nothing to composite, so neither line is fetched for it. A line skipped here is fetched for the
      // next row that needs it, from the same open bits (this row's are untouched).
      {
        // Line j's voxels [lo, hi) (lo >= hi: none); the last line asked is kept, as the next row's A is this row's B.
        auto reach = [&](int j, int* lo, int* hi) {
          if (j == reach_j) {
            *lo = reach_lo, *hi = reach_hi;
            return;
          }
          *lo = INT_MAX, *hi = INT_MIN;
          if (rle.has_line(j, k)) {
            const size_t li = rle.line_index(j, k);
            const uint32_t r0 = rle.line_runs[li], r1 = rle.line_runs[li + 1];
            if (r0 != r1) *lo = rle.runs[r0].begin, *hi = rle.runs[r1 - 1].end;
          }
          reach_j = j, reach_lo = *lo, reach_hi = *hi;
        };
        int a_lo = INT_MAX, a_hi = INT_MIN, b_lo, b_hi;
        if (fv > 0) reach(v - jo - 1, &a_lo, &a_hi);
        reach(v - jo, &b_lo, &b_hi);
        const int soi = io - u_lo + 1;
        int x_lo, x_hi;  // pixels [x_lo, x_hi) may composite
        if (need_a && need_b) {  // each line must reach the pixel
          if (a_lo >= a_hi || b_lo >= b_hi) continue;
          x_lo = std::max(a_lo, b_lo) + soi - 1, x_hi = std::min(a_hi, b_hi) + soi;
        } else if (need_b) {
          if (b_lo >= b_hi) continue;
          x_lo = b_lo + soi - 1, x_hi = b_hi + soi;
        } else {
          const int i_lo = std::min(a_lo, b_lo), i_hi = std::max(a_hi, b_hi);
          if (i_lo >= i_hi) continue;
          x_lo = i_lo + soi - 1, x_hi = i_hi + soi;
        }
        x_lo = std::max(x_lo, 0), x_hi = std::min(x_hi, width);
        if (x_lo >= x_hi || next_set_bit(open, x_lo) >= x_hi) continue;
      }
      PostLine* a = fv > 0 ? line(v - jo - 1, nullptr) : nullptr;  // B of the row before, when it was fetched
      PostLine* b = line(v - jo, a);
      // The pixels to visit, from the two lines' pixel spans (each in order and disjoint): those of each line
      // whose taps have weight, i.e. the intersection when both lines have (the union when neither has).
      spans.clear();
      {
        const Span *p = a ? a->pixels.begin() : nullptr, *pe = a ? a->pixels.end() : nullptr;
        const Span *q = b->pixels.begin(), *qe = b->pixels.end();
        if (need_a && need_b) {
          while (p != pe && q != qe) {
            const int lo = std::max(p->begin, q->begin), hi = std::min(p->end, q->end);
            if (lo < hi) spans.push({lo, hi});
            if (p->end < q->end) ++p;
            else ++q;
          }
        } else if (need_b) {
          for (; q != qe; ++q) spans.push(*q);
        } else {
          while (p != pe || q != qe) {
            const Span next = q == qe || (p != pe && p->begin < q->begin) ? *p++ : *q++;
            if (!spans.empty() && spans.back().end >= next.begin) spans.back().end = std::max(spans.back().end, next.end);
            else spans.push(next);
          }
        }
      }
      if (spans.empty()) continue;
      // A line not fetched reads as the zero slots of an empty buffer: weight fv = 0 then.
      const float* sa = a ? a->slots.data() : b->slots.data();
      const float* sb = b->slots.data();
      const float wa[4] = {a ? w[0] : 0.0f, a ? w[1] : 0.0f, w[2], w[3]};
      float* row = img.row(y);
      const uint64_t before = composited;  // a sample composited in this row: its spans' pixels may be written
      int done = 0;  // pixels before this are visited
      for (const Span& sp : spans) {
        int x = std::max(sp.begin, done);
        const int e = sp.end;
        while (true) {
          x = next_set_bit(open, x);  // the sentinel at `width` is set
          if (x >= e) break;
#if defined(__AVX2__) && defined(__FMA__)
          if constexpr (block8) {
            if (!t.one_pixel) {
              uint32_t lanes = uint32_t(bits_at(open, x)) & 0xffu;  // pixels x .. x + 7 open
              if (e - x < 8) lanes &= (1u << (e - x)) - 1;
              auto sums = [&](int c) {
                return tap_sums(sa + size_t(c) * P + x, sb + size_t(c) * P + x, _mm256_set1_ps(wa[0]),
                                _mm256_set1_ps(wa[1]), _mm256_set1_ps(wa[2]), _mm256_set1_ps(wa[3]));
              };
              composited += uint64_t(__builtin_popcount(composite_block8(row, x, width, lanes, sums, t, ert, open)));
              x += 8;
              continue;
            }
          }
#endif
          float* px = row + size_t(x) * C;
          if (composite_pixel<C, Magnitudes, block8>(px, sa + size_t(x) * S, sb + size_t(x) * S, P, wa, t)) {
            ++composited;
            if (px[C - 1] >= ert) img.set_open(y, x, false);
          }
          ++x;
        }
        done = std::max(done, e);
      }
      if (written && composited > before)  // spans sorted by begin; done: the largest end
        written->lo[size_t(y)] = std::min(written->lo[size_t(y)], spans.begin()->begin),
        written->hi[size_t(y)] = std::max(written->hi[size_t(y)], done);
    }
  });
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
PostRecords post_records(const RleVolume<Voxel>& rle, const ClassificationTable& table, const float* magnitudes) {
  const FlushSubnormals flush;  // as the fetches round theirs: the same halves
  PostRecords r;
  r.count = rle.voxels.size();
  const size_t plane = r.count + 2 * PostRecords::kPad;
  r.position.assign(plane, 0.0f);
  float* const p = r.position.data() + PostRecords::kPad;
  for (size_t n = 0; n < r.count; ++n) {
    const float pos = post_position(table, rle.voxels[n].cls);
    p[n] = pos < 0 ? kMissing : pos;  // a gap record: as a slot the fetch does not store
  }
  if constexpr (std::is_same_v<Voxel, VoxelShaded>) {
    if (!magnitudes) return r;
    r.gradient.assign(3 * plane, _Float16(0.0f));
    const float* const dirs = normal_directions();
    _Float16* const g = r.gradient.data() + PostRecords::kPad;
    for (size_t n = 0; n < r.count; ++n) {
      const float m = magnitudes[n];
      const float* d = dirs + size_t(rle.voxels[n].normal) * 3;
      for (int c = 0; c < 3; ++c) g[size_t(c) * plane + n] = static_cast<_Float16>(m * d[c]);  // fetch_line's m n
    }
  }
  return r;
}

template <class Voxel>
void composite_slices_post(const RleVolume<Voxel>& rle, const ViewFactorization& f, const PostTables& tables,
                           float ert_threshold, int k_begin, int k_end, IntermediateImage& image,
                           CompositeStats* stats, const float* magnitudes, const PostRecords* records) {
  if (image.channels != tables.channels)
    throw std::invalid_argument("composite_slices_post: the image's channels are not the tables'");
  if (!std::is_same_v<Voxel, VoxelShaded> || !tables.shade) magnitudes = nullptr;  // nothing to weight
  const int C = image.channels;
#if defined(__AVX2__) && defined(__FMA__)
  // Rows from the records: colour lit with the gradients' magnitudes, or grey unlit (unshaded records).
  const bool lit = std::is_same_v<Voxel, VoxelShaded> && magnitudes && C == 4;
  const bool grey = std::is_same_v<Voxel, VoxelUnshaded> && C == 2;
  if (records && !tables.one_pixel && (lit || grey)) {
    if (records->count != rle.voxels.size() || (lit && records->gradient.empty()))
      throw std::invalid_argument("composite_slices_post: the records are not this encoding's");
    if constexpr (std::is_same_v<Voxel, VoxelShaded>)
      composite_records<Voxel, true>(rle, *records, f, tables, ert_threshold, k_begin, k_end, image, stats);
    else
      composite_records<Voxel, false>(rle, *records, f, tables, ert_threshold, k_begin, k_end, image, stats);
    return;
  }
#endif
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
                                    float, int, int, IntermediateImage&, CompositeStats*, const float*,
                                    const PostRecords*);
template void composite_slices_post(const RleVolume<VoxelShaded>&, const ViewFactorization&, const PostTables&,
                                    float, int, int, IntermediateImage&, CompositeStats*, const float*,
                                    const PostRecords*);
template std::vector<float> encoding_magnitudes(const RleVolume<VoxelUnshaded>&, const std::vector<float>&);
template std::vector<float> encoding_magnitudes(const RleVolume<VoxelShaded>&, const std::vector<float>&);
template PostRecords post_records(const RleVolume<VoxelUnshaded>&, const ClassificationTable&, const float*);
template PostRecords post_records(const RleVolume<VoxelShaded>&, const ClassificationTable&, const float*);

}  // namespace sw
