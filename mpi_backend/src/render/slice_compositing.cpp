// slice_compositing.cpp: the slice-compositing loop (the renderer's hot loop).
//
// Per slice, every voxel line is fetched once (class -> premultiplied,
// corrected, shaded sample) into a dense scratch row laid out by the pixel it
// feeds; a line serves two intermediate rows (as B of row v and as A of row
// v+1), so fetching per line halves the table lookups of a per-row walk. Each
// row then blends its two fetched lines over the union of their runs' pixel
// spans, a block of pixels (16 floats) at a time, and composites with the
// over operator; opaque pixels are jumped with the links and masked inside a
// block. Every pixel goes through the same vector expression whatever block,
// span or window it falls in, so a rank's strip computes each pixel exactly as
// the whole image does.
//
// Variants by voxel record (shaded or not) and channel count (grey 2, colour
// 4) are one template, instantiated four times; nothing is copy-pasted.
#include "render/slice_compositing.h"

#include "render/simd.h"

#include <algorithm>
#include <climits>
#include <cmath>
#include <cstring>
#include <cstdlib>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#if defined(__SSE__)
#include <xmmintrin.h>
#endif

namespace sw {

namespace {

// Subnormal floats (specular terms far from a highlight, their products with
// small alphas) cost a microcode assist per operation on x86, several times
// the whole sample. While compositing they are flushed to zero (MXCSR FTZ and
// DAZ, restored on return). Only values below FLT_MIN (1.2e-38) change, and
// every renderer and rank composites through this same call, so results stay
// identical between them.
class FlushSubnormals {
 public:
#if defined(__SSE__)
  FlushSubnormals() : saved_(_mm_getcsr()) { _mm_setcsr(saved_ | 0x8040u); }  // FTZ | DAZ
  ~FlushSubnormals() { _mm_setcsr(saved_); }

 private:
  unsigned saved_;  // caller's MXCSR
#endif
};

// Premultiplied, corrected sample of one voxel record: operator() for one,
// stretch() for n consecutive records into n consecutive slots. With AVX-512
// a stretch is fetched 64 bytes of output at a time by gathers, the last
// block masked, so every voxel goes through the same instructions wherever
// its stretch starts or ends; elsewhere a stretch is a loop over operator().
template <class Voxel, int C>
struct VoxelFetch;

#if defined(__AVX512F__) && defined(__AVX512VL__) && defined(__AVX512BW__)
#define SW_GATHER_FETCH 1
// Mask of the first min(n, lanes) lanes.
inline unsigned first_lanes(int n, int lanes) { return n >= lanes ? (1u << lanes) - 1 : (1u << n) - 1; }
// Class indices of 4 voxels as 8 qword indices {2c, 2c + 1}: the two halves of a 16-byte entry.
inline __m256i entry_halves(__m128i cls) {
  const __m256i c = _mm256_permutevar8x32_epi32(_mm256_castsi128_si256(cls), _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3));
  return _mm256_add_epi32(_mm256_slli_epi32(c, 1), _mm256_setr_epi32(0, 1, 0, 1, 0, 1, 0, 1));
}
#endif

template <int C>
struct VoxelFetch<VoxelUnshaded, C> {
  const float* table;  // per class: C floats
  explicit VoxelFetch(const FrameTables& t) : table(C == 2 ? t.grey.data() : t.rgba.data()) {}
  inline sample_t<C> operator()(const VoxelUnshaded& v) const { return load_sample<C>(table + size_t(v.cls) * C); }

  inline void stretch(const VoxelUnshaded* v, float* dst, int n) const {
#ifdef SW_GATHER_FETCH
    constexpr int V = 16 / C;  // voxels per 64 bytes of output
    for (; n > 0; n -= V, v += V, dst += 16) {
      const __mmask8 m = __mmask8(first_lanes(n, V));
      const __m128i cls = _mm_cvtepu16_epi32(_mm_maskz_loadu_epi16(m, v));  // 4 or 8 indices
      __m512i e;
      __mmask8 mq;  // qwords of output
      if constexpr (C == 2) {
        mq = m;
        e = _mm512_mask_i32gather_epi64(_mm512_setzero_si512(), mq, _mm256_cvtepu16_epi32(_mm_maskz_loadu_epi16(m, v)),
                                        table, 8);
        (void)cls;
      } else {
        mq = __mmask8(first_lanes(2 * std::min(n, V), 8));
        e = _mm512_mask_i32gather_epi64(_mm512_setzero_si512(), mq, entry_halves(cls), table, 8);
      }
      _mm512_mask_storeu_epi64(dst, mq, e);
    }
#else
    for (; n > 0; --n, ++v, dst += C) store_sample<C>(dst, (*this)(*v));
#endif
  }
};

template <int C>
struct VoxelFetch<VoxelShaded, C> {
  const float* table;  // per class: C floats
  const float* shade;  // per normal: {diffuse factor, specular term}
  explicit VoxelFetch(const FrameTables& t) : table(C == 2 ? t.grey.data() : t.rgba.data()), shade(t.shade.data()) {}
  // shaded colour = colour * alpha * diffuse + alpha * specular (premultiplied); alpha unchanged
  inline sample_t<C> operator()(const VoxelShaded& v) const {
    const sample_t<C> e = load_sample<C>(table + size_t(v.cls) * C);
    const v2 s = load_sample<2>(shade + size_t(v.normal) * 2);
    const float a = e[C - 1];
    const sample_t<C> lit = e * s[0] + s[1] * a;
    if constexpr (C == 4) return __builtin_shufflevector(lit, e, 0, 1, 2, 7);
    else return __builtin_shufflevector(lit, e, 0, 3);
  }

  inline void stretch(const VoxelShaded* v, float* dst, int n) const {
#ifdef SW_GATHER_FETCH
    static_assert(sizeof(VoxelShaded) == 4, "a shaded voxel is {class, normal} in 32 bits");
    constexpr int V = 16 / C;  // voxels per 64 bytes of output
    for (; n > 0; n -= V, v += V, dst += 16) {
      const __mmask8 m = __mmask8(first_lanes(n, V));
      __m512 e, s0, s1;  // entries; diffuse and specular terms, each spread over its voxel's channels
      __mmask16 alpha_lanes;
      if constexpr (C == 2) {
        const __m256i rec = _mm256_maskz_loadu_epi32(m, v);
        const __m256i cls = _mm256_and_si256(rec, _mm256_set1_epi32(0xffff)), nrm = _mm256_srli_epi32(rec, 16);
        e = _mm512_castsi512_ps(_mm512_mask_i32gather_epi64(_mm512_setzero_si512(), m, cls, table, 8));
        const __m512 sh = _mm512_castsi512_ps(_mm512_mask_i32gather_epi64(_mm512_setzero_si512(), m, nrm, shade, 8));
        s0 = _mm512_moveldup_ps(sh);
        s1 = _mm512_movehdup_ps(sh);
        alpha_lanes = 0xaaaa;
      } else {
        const __m128i rec = _mm_maskz_loadu_epi32(m, v);
        const __m128i cls = _mm_and_si128(rec, _mm_set1_epi32(0xffff)), nrm = _mm_srli_epi32(rec, 16);
        const __mmask8 mq = __mmask8(first_lanes(2 * std::min(n, V), 8));
        e = _mm512_castsi512_ps(_mm512_mask_i32gather_epi64(_mm512_setzero_si512(), mq, entry_halves(cls), table, 8));
        const __m512 sh = _mm512_castps256_ps512(
            _mm256_castsi256_ps(_mm256_mmask_i32gather_epi64(_mm256_setzero_si256(), m, nrm, shade, 8)));
        s0 = _mm512_permutexvar_ps(_mm512_setr_epi32(0, 0, 0, 0, 2, 2, 2, 2, 4, 4, 4, 4, 6, 6, 6, 6), sh);
        s1 = _mm512_permutexvar_ps(_mm512_setr_epi32(1, 1, 1, 1, 3, 3, 3, 3, 5, 5, 5, 5, 7, 7, 7, 7), sh);
        alpha_lanes = 0x8888;
      }
      const __m512 a = C == 2 ? _mm512_movehdup_ps(e) : _mm512_permute_ps(e, 0xff);
      const __m512 lit = _mm512_fmadd_ps(e, s0, _mm512_mul_ps(s1, a));
      _mm512_mask_storeu_ps(dst, __mmask16(first_lanes(C * std::min(n, V), 16)), _mm512_mask_blend_ps(alpha_lanes, lit, e));
    }
#else
    for (; n > 0; --n, ++v, dst += C) store_sample<C>(dst, (*this)(*v));
#endif
  }
};

// How a sample joins its pixel: the over operator (composite) or a projection's merge (blend.h).
enum class SampleOp { over, max, add };

// A span [begin, end) of local pixels or scratch slots.
struct Span {
  int begin, end;
};

// FetchedLine Definition: one voxel line of the current slice, fetched.
// Slot s holds voxel i = s - 1 + u_lo - io, the voxel that feeds local pixel
// x = s - 1 with weight (1-fu) and pixel x + 1 with weight fu; so pixel x
// reads slots x (left tap, i-1) and x + 1 (right tap, i). Slots outside
// `written` are zero (a transparent voxel fetches as zero), and are zeroed
// again when the line is dropped, so no row is ever cleared whole.
struct FetchedLine {
  float* slots = nullptr;        // (width + 1 + block) * C floats
  std::vector<Span> written;     // slot ranges holding fetched voxels (capacity: a line's runs)
  std::vector<Span> pixels;      // local pixel spans the line's runs reach (sorted, disjoint)
  int n_written = 0, n_pixels = 0;  // entries in use
};

// 64 bits of a row's bit array from bit p on (p >= 0; the array has a word past p's).
inline uint64_t bits_at(const uint64_t* w, int p) {
  const int i = p >> 6, s = p & 63;
  return (w[i] >> s) | ((w[i + 1] << 1) << (63 - s));
}

// Fetches line (j, k) of `rle` into `out` (which is clear): the voxels that
// feed open window pixels, and the pixel spans [b + io, e + io + reach) of
// its runs. The line's consumers are the rows with open bits `o0` and `o1`
// (the same row twice when there is one). Slot s feeds pixels s - 1 and s, so
// it is needed when one of them is open in either row; the needed stretches
// of each run are found 64 slots at a time from the bits. An opaque pixel may
// read an unfetched (zero) slot, but its result is discarded. A run with no
// needed slot has only opaque pixels in both rows: it adds no span either.
template <class Voxel, int C>
void fetch_line(const RleVolume<Voxel>& rle, int j, int k, const VoxelFetch<Voxel, C> fetch, int io, int reach,
                int u_lo, int width, const uint64_t* o0, const uint64_t* o1, FetchedLine* out) {
  if (!rle.has_line(j, k)) return;
  const size_t li = rle.line_index(j, k);
  const Run* r = rle.runs.data() + rle.line_runs[li];
  const Run* const end = rle.runs.data() + rle.line_runs[li + 1];
  const int slot_of_i = io - u_lo + 1;  // slot = i + slot_of_i
  // Needed slots p .. p+63: pixel s-1 or s open in either row.
  auto need_bits = [&](int p) {
    const uint64_t open = bits_at(o0, p) | bits_at(o1, p);  // pixels p .. p+63
    return open | (p > 0 ? bits_at(o0, p - 1) | bits_at(o1, p - 1) : open << 1);
  };
  for (; r < end; ++r) {
    const int i0 = std::max(r->begin, -slot_of_i), i1 = std::min(r->end, width + 1 - slot_of_i);
    if (i0 >= i1) continue;
    const int t1 = i1 + slot_of_i;  // slots [i0 + slot_of_i, t1), within [0, width]
    const Voxel* const vx = rle.voxels.data() + r->data - r->begin - slot_of_i;  // voxel of slot t: vx[t]
    const int fetched_before = out->n_written;
    int t = i0 + slot_of_i;
    while (t < t1) {
      // The next needed slot...
      uint64_t need = need_bits(t);
      if (need == 0) {
        t += 64;
        continue;
      }
      const int z = __builtin_ctzll(need);
      t += z;
      if (t >= t1) break;
      // ... and the first one after it that is not needed.
      const uint64_t gap = ~(need >> z);  // bit 0 clear; ones past the window's end
      int stop = t + (gap ? __builtin_ctzll(gap) : 64);
      if (stop - t >= 64 - z) {  // the stretch reaches the window's end: scan on
        while (stop < t1) {
          const uint64_t g = ~need_bits(stop);
          if (g) {
            stop += __builtin_ctzll(g);
            break;
          }
          stop += 64;
        }
      }
      stop = std::min(stop, t1);
      if (out->n_written > 0 && out->written[out->n_written - 1].end == t) {
        out->written[out->n_written - 1].end = stop;
      } else {
        if (size_t(out->n_written) == out->written.size()) out->written.resize(2 * out->written.size() + 8);
        out->written[out->n_written++] = {t, stop};
      }
      fetch.stretch(vx + t, out->slots + size_t(t) * C, stop - t);
      t = stop;
    }
    if (out->n_written == fetched_before) continue;  // hidden behind opaque pixels
    const int b = std::max(r->begin + io - u_lo, 0), e = std::min(r->end + io + reach - u_lo, width);
    if (b < e) out->pixels[out->n_pixels++] = {b, e};
  }
}

// Asks the caches for line (j, k)'s runs and voxels, a few rows before the
// line is fetched: a view touches a few voxels in each of many lines spread
// over megabytes, so a fetch would otherwise wait on memory for most lines.
template <class Voxel>
inline void prefetch_line(const RleVolume<Voxel>& rle, int j, int k) {
  if (!rle.has_line(j, k)) return;
  const size_t li = rle.line_index(j, k);
  const uint32_t r0 = rle.line_runs[li], r1 = rle.line_runs[li + 1];
  if (r0 == r1) return;
  const Run& last = rle.runs[r1 - 1];
  const char* p = reinterpret_cast<const char*>(rle.voxels.data() + rle.runs[r0].data);
  const char* const e = reinterpret_cast<const char*>(rle.voxels.data() + last.data + (last.end - last.begin));
  for (; p < e; p += 64) __builtin_prefetch(p);
  __builtin_prefetch(e - 1);
}

// Lines [*j0, *j1) of slice k hold every run of the slice (empty range: none).
// line_runs only grows, so both ends are binary searches.
template <class Voxel>
void nonempty_lines(const RleVolume<Voxel>& rle, int k, int* j0, int* j1) {
  *j0 = *j1 = rle.j_begin;
  if (!rle.has_line(rle.j_begin, k)) return;
  const uint32_t* const first = rle.line_runs.data() + rle.line_index(rle.j_begin, k);
  const uint32_t* const last = first + (rle.j_end - rle.j_begin);  // the entry closing the slice's last line
  // Line j holds runs iff first[j + 1] > first[j]; the first such j, and one past the last.
  *j0 = rle.j_begin + int(std::upper_bound(first, last, *first) - first) - 1;
  *j1 = rle.j_begin + int(std::lower_bound(first, last, *last) - first);
  if (*j1 < *j0) *j1 = *j0;  // no run at all
}

template <int C>
void clear_line(FetchedLine* line) {
  // 64-byte stores from each span's first slot (the line has a block of
  // padding past its last slot): a call of memset per span costs more.
  for (int n = 0; n < line->n_written; ++n) {
    const Span s = line->written[n];
    float* p = line->slots + size_t(s.begin) * C;
    for (int f = (s.end - s.begin) * C; f > 0; f -= 16, p += 16) store_vec(p, v16f{});
  }
  line->n_written = line->n_pixels = 0;
}

// Blends and composites one block of pixels [x, x + P) of a row, of which the
// first n are open pixels to composite. Sample (see slice_compositing.h):
//     S = fu*fv*A[i-1] + (1-fu)*fv*A[i] + fu*(1-fv)*B[i-1] + (1-fu)*(1-fv)*B[i],
// and over, I <- I + (1 - I_alpha) S, on those n pixels only. Returns the
// pixels (bit l: pixel x + l) whose alpha reached the threshold: now opaque.
// The sum is evaluated as fma(w_br, B[i], fma(w_bl, B[i-1], fma(w_al, A[i-1],
// w_ar * A[i]))) and over as fma(1 - I_alpha, S, I), on every target: the
// generic vectors contract to that, and the AVX2 form spells it out.
#if defined(__AVX2__) && defined(__FMA__) && !defined(__AVX512F__)
// AVX2: a block is two 8-float registers. GCC lowers the generic 16-float
// vectors' shuffles (alpha splat, alpha lanes, pixel masks) to per-element
// moves through the stack on this target, which cost more than the blend;
// here each is one or two instructions.
template <int C, SampleOp Op>
struct BlockCompositor {
  static constexpr int P = PixelBlock<C>::P;
  float w_al, w_ar, w_bl, w_br;  // bilinear weights of A[i-1], A[i], B[i-1], B[i]
  float ert;                     // a pixel whose alpha reaches this turns opaque
  uint64_t composited = 0;       // samples with non-zero alpha blended

  uint64_t composited_count() const { return composited; }

  // One bit per pixel of the block (bit l: pixel l) where `alpha op t` holds in x0 | x1.
  template <int Cmp>
  static inline unsigned alpha_bits(__m256 x0, __m256 x1, __m256 t) {
    if constexpr (C == 2) {
      // Alphas in order: {x0.1, x0.3, x1.1, x1.3 | x0.5, x0.7, x1.5, x1.7} -> pixels 0..7.
      const __m256 al = _mm256_shuffle_ps(x0, x1, 0xdd);
      const __m256 ord = _mm256_castpd_ps(_mm256_permute4x64_pd(_mm256_castps_pd(al), 0xd8));
      return unsigned(_mm256_movemask_ps(_mm256_cmp_ps(ord, t, Cmp)));
    } else {
      const unsigned m0 = unsigned(_mm256_movemask_ps(_mm256_cmp_ps(x0, t, Cmp)));
      const unsigned m1 = unsigned(_mm256_movemask_ps(_mm256_cmp_ps(x1, t, Cmp)));
      return ((m0 >> 3) & 1u) | ((m0 >> 6) & 2u) | ((m1 >> 1) & 4u) | ((m1 >> 4) & 8u);
    }
  }

  inline uint64_t operator()(float* px, const float* a, const float* b, int n) {
    const __m256 wal = _mm256_set1_ps(w_al), war = _mm256_set1_ps(w_ar);
    const __m256 wbl = _mm256_set1_ps(w_bl), wbr = _mm256_set1_ps(w_br);
    // Pixel of each float lane, per half; a lane is composited when its pixel < n.
    const __m256i lane_px0 = C == 2 ? _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3) : _mm256_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1);
    const __m256i lane_px1 = C == 2 ? _mm256_setr_epi32(4, 4, 5, 5, 6, 6, 7, 7) : _mm256_setr_epi32(2, 2, 2, 2, 3, 3, 3, 3);
    const __m256i nn = _mm256_set1_epi32(n);
    __m256 smp[2], res[2];
    for (int h = 0; h < 2; ++h) {
      const int o = 8 * h;
      __m256 s = _mm256_mul_ps(war, _mm256_loadu_ps(a + C + o));
      s = _mm256_fmadd_ps(wal, _mm256_loadu_ps(a + o), s);
      s = _mm256_fmadd_ps(wbl, _mm256_loadu_ps(b + o), s);
      s = _mm256_fmadd_ps(wbr, _mm256_loadu_ps(b + C + o), s);
      const __m256 acc = _mm256_loadu_ps(px + o);
      __m256 blended;
      if constexpr (Op == SampleOp::over) {
        const __m256 ia = C == 2 ? _mm256_movehdup_ps(acc) : _mm256_permute_ps(acc, 0xff);  // I_alpha per channel
        blended = _mm256_fmadd_ps(_mm256_sub_ps(_mm256_set1_ps(1.0f), ia), s, acc);          // I += (1 - I_alpha) S
      } else if constexpr (Op == SampleOp::max) {
        blended = _mm256_blendv_ps(acc, s, _mm256_cmp_ps(acc, s, _CMP_LT_OQ));  // I = max(I, S): S where I < S
      } else {
        blended = _mm256_add_ps(acc, s);  // I += S
      }
      const __m256 in = _mm256_castsi256_ps(_mm256_cmpgt_epi32(nn, h == 0 ? lane_px0 : lane_px1));
      res[h] = _mm256_blendv_ps(acc, blended, in);
      _mm256_storeu_ps(px + o, res[h]);
      smp[h] = s;
    }
    const unsigned in_bits = n >= P ? (1u << P) - 1 : (1u << n) - 1;
    composited += unsigned(__builtin_popcount(alpha_bits<_CMP_GT_OQ>(smp[0], smp[1], _mm256_setzero_ps()) & in_bits));
    return alpha_bits<_CMP_GE_OQ>(res[0], res[1], _mm256_set1_ps(ert)) & in_bits;
  }
};
#else
template <int C, SampleOp Op>
struct BlockCompositor {
  using PB = PixelBlock<C>;
  using pi = typename PB::pi;
  float w_al, w_ar, w_bl, w_br;  // bilinear weights of A[i-1], A[i], B[i-1], B[i]
  float ert;                     // a pixel whose alpha reaches this turns opaque
  pi composited{};               // per lane: minus the samples with non-zero alpha blended

  uint64_t composited_count() const {
    uint64_t n = 0;
    for (int l = 0; l < PB::P; ++l) n += uint64_t(-int64_t(composited[l]));
    return n;
  }

  inline uint64_t operator()(float* px, const float* a, const float* b, int n) {
    const v16f al = load_vec<v16f>(a), ar = load_vec<v16f>(a + C);
    const v16f bl = load_vec<v16f>(b), br = load_vec<v16f>(b + C);
    const v16f sample = w_al * al + w_ar * ar + w_bl * bl + w_br * br;
    const v16f acc = load_vec<v16f>(px);
    v16f blended;
    if constexpr (Op == SampleOp::over) blended = acc + (1.0f - PB::splat_alpha(acc)) * sample;  // I += (1 - I_alpha) S
    else if constexpr (Op == SampleOp::max) blended = acc < sample ? sample : acc;               // I = max(I, S)
    else blended = acc + sample;                                                                  // I += S
    const v16f result = (PB::pixel_of_lane() < n) ? blended : acc;
    store_vec(px, result);
    const pi in = PB::iota() < n;
    composited += in & (PB::alphas(sample) > 0.0f);
    return lane_bits(in & (PB::alphas(result) >= ert));
  }
};
#endif

// Composites local pixels [x0, e) of a row from fetched lines A and B: each
// stretch of open pixels, a block at a time. The pixels turning opaque are
// gathered in registers (a word and the next) and cleared from the row's open
// bits as the stretch moves on: no store-to-load chain from block to block.
template <int C, SampleOp Op>
void composite_span(float* row, uint64_t* open, int width, const float* a, const float* b, int x0, int e,
                    BlockCompositor<C, Op>& blk_out, uint64_t* skipped) {
  constexpr int P = PixelBlock<C>::P;
  BlockCompositor<C, Op> blk = blk_out;  // weights and counters in registers
  int visited = 0;                   // open pixels composited
  int x = x0;
  while (true) {
    x = next_set_bit(open, x);  // the sentinel at `width` is set
    if (x >= e) break;
    const int stretch_end = std::min(e, next_clear_bit(open, x));
    visited += stretch_end - x;
    int word = x >> 6;                    // opaque bits pending for open[word] and open[word + 1]
    uint64_t lo = 0, hi = 0;
    for (;; x += P) {
      const int n = stretch_end - x;
      uint64_t opaque;
      if (x + P <= width) {
        opaque = blk(row + size_t(x) * C, a + size_t(x) * C, b + size_t(x) * C, n);
      } else {
        // The window's last pixels: the same block through a copy, so no load or
        // store leaves the row (the scratch slots are padded for the block).
        const int m = width - x;
        alignas(64) float px[16] = {};
        std::memcpy(px, row + size_t(x) * C, size_t(m) * C * sizeof(float));
        opaque = blk(px, a + size_t(x) * C, b + size_t(x) * C, n);
        std::memcpy(row + size_t(x) * C, px, size_t(m) * C * sizeof(float));
      }
      if ((x >> 6) != word) {  // moved on by one word (P < 64)
        open[word] &= ~lo;
        lo = hi;
        hi = 0;
        ++word;
      }
      const int s = x & 63;
      lo |= opaque << s;
      hi |= (opaque >> 1) >> (63 - s);
      if (n <= P) break;
    }
    open[word] &= ~lo;
    open[word + 1] &= ~hi;
    x = stretch_end;
  }
  *skipped += (e - x0) - visited;
  blk_out = blk;
}

constexpr int kPrefetchRows = 4;  // lines are asked for this many rows before they are fetched

template <class Voxel, int C, SampleOp Op>
void composite_impl(const RleVolume<Voxel>& rle, const ViewFactorization& f, const FrameTables& tables, float ert,
                    int k_begin, int k_end, IntermediateImage& img, CompositeStats* stats) {
  constexpr int P = PixelBlock<C>::P;
  const FlushSubnormals flush;
  const VoxelFetch<Voxel, C> fetch(tables);
  const int width = img.width;
  const int u_lo = img.u0;                             // window, global u
  const int v_lo = img.v0, v_hi = img.v0 + img.height;
  uint64_t skipped = 0;
  if (width <= 0) return;

  // Scratch: three fetched lines (zero outside what they hold) and their
  // span lists; sized per call, reused across calls (buffers only grow).
  thread_local std::vector<float> slot_store;
  thread_local FetchedLine lines[3];
  const size_t line_floats = (size_t(width) + 1 + P + 15) / 16 * 16 * C;  // multiple of 16 floats
  if (slot_store.size() < 3 * line_floats + 16) slot_store.resize(3 * line_floats + 16, 0.0f);
  float* base = slot_store.data();
  base += (16 - (reinterpret_cast<uintptr_t>(base) / sizeof(float)) % 16) % 16;  // 64-byte aligned
  lines[0].slots = base;
  lines[1].slots = base + line_floats;
  lines[2].slots = base + 2 * line_floats;
  for (FetchedLine& l : lines) {
    if (l.written.size() < rle.max_line_runs) l.written.resize(rle.max_line_runs);
    if (l.pixels.size() < rle.max_line_runs) l.pixels.resize(rle.max_line_runs);
  }

  BlockCompositor<C, Op> blk{};
  blk.ert = ert;
  k_begin = std::max(k_begin, rle.k_begin);
  k_end = std::min(k_end, rle.k_end);
  for (int n = 0; n < f.nk; ++n) {
    const int k = f.slice_at(n);  // front to back
    if (k < k_begin || k >= k_end) continue;
    const double ou = f.offset_u(k), ov = f.offset_v(k);
    const int io = static_cast<int>(std::floor(ou)), jo = static_cast<int>(std::floor(ov));
    const float fu = static_cast<float>(ou - io), fv = static_cast<float>(ov - jo);
    const int reach = fu > 0 ? 1 : 0;
    // Rows this slice reaches: line j feeds v = j + jo (and j + jo + 1 when
    // fv > 0), for the lines [j0, j1) between the slice's first and last line
    // with a run (a slice of an opaque object has empty lines above and below it).
    int j0 = 0, j1 = 0;
    nonempty_lines(rle, k, &j0, &j1);
    const int row_lo = std::max(v_lo, j0 + jo);
    const int row_hi = std::min(v_hi, j1 + jo + (fv > 0 ? 1 : 0));
    if (row_lo >= row_hi) continue;
    // Bilinear weights: A = line v-jo-1 (weight fv), B = line v-jo (1-fv); l = i-1, r = i.
    blk.w_al = fv * fu;
    blk.w_ar = fv * (1 - fu);
    blk.w_bl = (1 - fv) * fu;
    blk.w_br = (1 - fv) * (1 - fu);
    // Row w is composited by this slice and still has an open pixel.
    auto row_open = [&](int w) { return w >= row_lo && w < row_hi && first_open(img, w - v_lo, 0) < width; };
    // Fetches line w - jo (B of row w, A of row w + 1) where those rows need it.
    auto fetch_for = [&](int w, FetchedLine* into) {
      const bool as_b = row_open(w), as_a = fv > 0 && row_open(w + 1);
      if (!as_b && !as_a) return;
      const uint64_t* o0 = img.open_row((as_b ? w : w + 1) - v_lo);
      const uint64_t* o1 = img.open_row((as_a ? w + 1 : w) - v_lo);
      fetch_line(rle, w - jo, k, fetch, io, reach, u_lo, width, o0, o1, into);
    };
    // Three lines in flight: A and B of row v, and B of row v + 1, fetched
    // one row ahead so its stores have drained before the blend reads them.
    FetchedLine* a = &lines[0];  // line v-jo-1
    FetchedLine* b = &lines[1];  // line v-jo
    FetchedLine* c = &lines[2];  // line v-jo+1
    fetch_for(row_lo - 1, a);
    fetch_for(row_lo, b);
    for (int v = row_lo; v < row_hi; ++v) {
      prefetch_line(rle, v + kPrefetchRows - jo, k);
      if (v + 1 < row_hi) fetch_for(v + 1, c);
      const int na = fv > 0 ? a->n_pixels : 0, nb = b->n_pixels;
      if (na + nb > 0) {
        if (!row_open(v)) {
          skipped += width;  // the whole row is opaque already
        } else {
          float* row = img.row(v - v_lo);
          uint64_t* open = img.open_row(v - v_lo);
          // Union of the two sorted span lists, merged by begin and coalesced.
          const Span* sa = a->pixels.data();
          const Span* sb = b->pixels.data();
          const Span* const ea = sa + na;
          const Span* const eb = sb + nb;
          while (sa < ea || sb < eb) {
            const Span* take = (sb == eb || (sa < ea && sa->begin <= sb->begin)) ? sa++ : sb++;
            int s0 = take->begin, s1 = take->end;
            while (true) {  // absorb every span that starts inside [s0, s1)
              if (sa < ea && sa->begin <= s1) s1 = std::max(s1, (sa++)->end);
              else if (sb < eb && sb->begin <= s1) s1 = std::max(s1, (sb++)->end);
              else break;
            }
            composite_span<C, Op>(row, open, width, a->slots, b->slots, s0, s1, blk, &skipped);
          }
        }
      }
      clear_line<C>(a);
      FetchedLine* done = a;
      a = b;
      b = c;
      c = done;
    }
    clear_line<C>(a);
    clear_line<C>(b);
  }
  if (stats) {
    stats->voxels_composited += blk.composited_count();
    stats->opaque_skipped += skipped;
  }
}

}  // namespace

template <class Voxel>
void composite_slices(const RleVolume<Voxel>& rle, const ViewFactorization& f, const FrameTables& tables,
                      float ert_threshold, int k_begin, int k_end, IntermediateImage& image, CompositeStats* stats,
                      BlendMode mode) {
  if (mode == BlendMode::composite) {
    if (image.channels == 2)
      composite_impl<Voxel, 2, SampleOp::over>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats);
    else
      composite_impl<Voxel, 4, SampleOp::over>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats);
    return;
  }
  // Projections: unshaded class records, two floats per pixel (blend.h).
  if constexpr (std::is_same_v<Voxel, VoxelUnshaded>) {
    if (image.channels != 2) throw std::invalid_argument("composite_slices: a projection image has 2 channels");
    if (mode == BlendMode::average)
      composite_impl<Voxel, 2, SampleOp::add>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats);
    else
      composite_impl<Voxel, 2, SampleOp::max>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats);
  } else {
    throw std::invalid_argument(std::string("composite_slices: blend ") + blend_mode_name(mode) +
                                " projects unshaded class records");
  }
}

template void composite_slices(const RleVolume<VoxelUnshaded>&, const ViewFactorization&, const FrameTables&, float,
                               int, int, IntermediateImage&, CompositeStats*, BlendMode);
template void composite_slices(const RleVolume<VoxelShaded>&, const ViewFactorization&, const FrameTables&, float,
                               int, int, IntermediateImage&, CompositeStats*, BlendMode);

}  // namespace sw
