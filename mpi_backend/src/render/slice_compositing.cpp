// slice_compositing.cpp: the slice-compositing loop (the renderer's hot loop).
//
// Per slice, every voxel line is fetched once (class -> premultiplied,
// corrected, shaded sample) into a dense scratch row laid out by the pixel it
// feeds; a line serves two intermediate rows (as B of row v and as A of row
// v+1), so fetching per line halves the table lookups of a per-row walk; the
// fetch walks the runs with the open pixels' bits and skips what is hidden.
// Each row then blends its two fetched lines on the open pixels they reach,
// found 64 at a time from the bits, a block of pixels (16 floats) at a time,
// and composites with the over operator; opaque pixels are masked inside a
// block. Every pixel goes through the same vector expression whatever block,
// span or window it falls in, so a rank's strip computes each pixel exactly as
// the whole image does.
//
// Where a slice composites few pixels a row (an opaque surface: most of a row is
// opaque already), the lines' scratch, bits and clearing cost more than the
// pixels: such slices take their rows straight from the voxel runs instead
// (composite_row_direct), with the same arithmetic per pixel.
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
#elif defined(__FMA__)
    if constexpr (C == 2) {
      // Grey in scalars: the lit lane of operator() as the machine computes it,
      // fma(L, diffuse, specular * alpha), without its unused second lane.
      for (; n > 0; --n, ++v, dst += 2) {
        const float* e = table + size_t(v->cls) * 2;
        const float* sh = shade + size_t(v->normal) * 2;
        const float a = e[1];
        dst[0] = std::fma(e[0], sh[0], sh[1] * a);
        dst[1] = a;
      }
    } else {
      for (; n > 0; --n, ++v, dst += C) store_sample<C>(dst, (*this)(*v));
    }
#else
    for (; n > 0; --n, ++v, dst += C) store_sample<C>(dst, (*this)(*v));
#endif
  }
};

// How a sample joins its pixel: the over operator (composite) or a projection's merge (blend.h).
enum class SampleOp { over, max, add };

// FetchedLine Definition: one voxel line of the current slice, fetched.
// Slot s holds voxel i = s - 1 + u_lo - io, the voxel that feeds local pixel
// x = s - 1 with weight (1-fu) and pixel x + 1 with weight fu; so pixel x
// reads slots x (left tap, i-1) and x + 1 (right tap, i). `fetched` has bit s
// set for each written slot, so a row finds the pixels a line reaches a word
// (64 pixels) at a time; the other slots are zero (a transparent voxel fetches
// as zero), and the written ones are zeroed again, from the bits, when the
// line is dropped, so no row is ever cleared whole.
struct FetchedLine {
  float* slots = nullptr;           // (width + 1 + block) * C floats, 64-byte aligned
  uint64_t* fetched = nullptr;      // bit s: slot s written (the window's open words long)
  int word_lo = INT_MAX, word_hi = -1;  // words of `fetched` that may be non-zero
};

// Records slots [a, b) (a < b, after every slot recorded before) as written.
inline void mark_written(FetchedLine* out, int a, int b) {
  const int wa = a >> 6, wb = (b - 1) >> 6;
  const uint64_t first = ~uint64_t(0) << (a & 63), last = ~uint64_t(0) >> (63 - ((b - 1) & 63));
  if (wa == wb) {
    out->fetched[wa] |= first & last;
  } else {
    out->fetched[wa] |= first;
    for (int w = wa + 1; w < wb; ++w) out->fetched[w] = ~uint64_t(0);
    out->fetched[wb] |= last;
  }
  out->word_lo = std::min(out->word_lo, wa);
  out->word_hi = wb;
}

// Fetches line `li` of `rle` (a line with runs) into `out` (which is clear):
// the voxels that feed open window pixels. The line's consumers are the rows
// with open bits `o0` and `o1` (the same row twice when there is one). Slot s
// feeds pixels s - 1 and s, so it is needed when one of them is open in
// either row. The walk follows the needed slots, 64 at a time from the bits, and
// the runs together (as VolPack's opaque-pixel links skip the runs behind
// opaque pixels): a run that ends before the next needed slot is passed over
// by its end alone, so the voxels of hidden runs are never read. A needed
// stretch runs on over hidden gaps of fewer than kBridge slots inside a run
// (their voxels feed only opaque pixels, whose results are discarded, so
// fetching them changes nothing and saves a stretch); an opaque pixel may
// likewise read an unfetched (zero) slot.
constexpr int kBridge = 4;
template <class Voxel, int C>
void fetch_line(const RleVolume<Voxel>& rle, size_t li, const VoxelFetch<Voxel, C>& fetch, int slot_of_i, int width,
                const uint64_t* o0, const uint64_t* o1, FetchedLine* out) {
  const Run* r = rle.runs.data() + rle.line_runs[li];
  const Run* const end = rle.runs.data() + rle.line_runs[li + 1];
  // Slots [0, width] of the window; the line's voxels lie in [first begin, last end).
  const int t_hi = std::min(end[-1].end + slot_of_i, width + 1);
  int t = std::max(r->begin + slot_of_i, 0);
  if (t >= t_hi) return;
  // Needed slots p .. p+63: pixel s-1 or s open in either row, i.e. the open
  // pixels p .. p+63, those shifted by one, and pixel p-1.
  auto need_bits = [&](int p) {
    const int i = p >> 6, s = p & 63;
    const uint64_t w0 = o0[i] | o1[i], w1 = o0[i + 1] | o1[i + 1];  // the rows' open words, merged
    const uint64_t open = (w0 >> s) | ((w1 << 1) << (63 - s));      // pixels p .. p+63
    const uint64_t before = s > 0 ? (w0 >> (s - 1)) & 1 : i > 0 ? (o0[i - 1] | o1[i - 1]) >> 63 : 0;
    return open | (open << 1) | before;
  };
  while (t < t_hi) {
    // The run holding slot t or the first after it: hidden runs pass by their end.
    while (r->end + slot_of_i <= t) ++r;  // the last run ends at or past t_hi
    t = std::max(t, r->begin + slot_of_i);
    if (t >= t_hi) break;
    uint64_t here = need_bits(t);  // slots t .. t+63
    if (!(here & 1)) {  // slot t is hidden: on to the next needed one
      t += here ? __builtin_ctzll(here) : 64;
      continue;
    }
    // The stretch ends at the run's end or at the first hidden gap of kBridge slots or more.
    const int t1 = std::min(r->end + slot_of_i, width + 1);  // the run's last slot in the window, plus one
    int stop = t;
    while (true) {
      const uint64_t gap = ~here;  // bit 0 clear
      if (gap == 0) {              // needed to the word's end: on to the next word
        stop += 64;
        if (stop >= t1) break;
        here = need_bits(stop);
        continue;
      }
      stop += __builtin_ctzll(gap);  // the first hidden slot
      if (stop >= t1) break;
      here = need_bits(stop);
      if ((here & ((uint64_t(1) << kBridge) - 1)) == 0) break;  // a long gap
      stop += __builtin_ctzll(here);  // bridged to the next needed slot
      if (stop >= t1) break;
      here >>= __builtin_ctzll(here);
    }
    stop = std::min(stop, t1);
    mark_written(out, t, stop);
    const Voxel* const vx = rle.voxels.data() + r->data - r->begin - slot_of_i;  // voxel of slot t: vx[t]
    fetch.stretch(vx + t, out->slots + size_t(t) * C, stop - t);
    t = stop;
  }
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

// Zeroes 16 floats as two 8-float stores (GCC lowers a 16-float vector's
// store to four 16-byte ones on AVX2; one 64-byte store with AVX-512).
inline void zero16(float* p) {
  store_vec(p, v8f{});
  store_vec(p + 8, v8f{});
}

template <int C>
void clear_line(FetchedLine* line) {
  // Each group of 16 / C slots (16 floats, 64 aligned bytes) holding a
  // written slot is zeroed with two 32-byte stores, found from the bits, and
  // then the bits (a word or two as a rule).
  constexpr int S = 16 / C;  // slots per group
  constexpr uint64_t kGroup = (uint64_t(1) << S) - 1;
  for (int w = line->word_lo; w <= line->word_hi; ++w) {
    for (uint64_t bits = line->fetched[w]; bits;) {
      const int g = __builtin_ctzll(bits) & ~(S - 1);  // the group's first slot in the word
      zero16(line->slots + size_t(64 * w + g) * C);
      bits &= ~(kGroup << g);
    }
    line->fetched[w] = 0;
  }
  line->word_lo = INT_MAX;
  line->word_hi = -1;
}

// Blends and composites one block of pixels [x, x + P) of a row, those with
// their bit set in `lanes` (bit l: pixel x + l). Sample (see slice_compositing.h):
//     S = fu*fv*A[i-1] + (1-fu)*fv*A[i] + fu*(1-fv)*B[i-1] + (1-fu)*(1-fv)*B[i],
// and over, I <- I + (1 - I_alpha) S, on those pixels only. Returns the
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

  // kUsesA false: fv = 0 (w_al = w_ar = 0); kReach false: fu = 0 (w_al = w_bl = 0). The
  // taps of zero weight are left out: fma(0, x, y) is y for a finite tap x (+0 for y = -0,
  // and a -0 sample leaves every pixel as +0 does: I + (1 - I_alpha) * -0 is I), so every
  // variant gives the pixels of the full sum.
  template <bool kUsesA = true, bool kReach = true>
  inline uint64_t operator()(float* px, const float* a, const float* b, unsigned lanes) {
    const __m256 wal = _mm256_set1_ps(w_al), war = _mm256_set1_ps(w_ar);
    const __m256 wbl = _mm256_set1_ps(w_bl), wbr = _mm256_set1_ps(w_br);
    // The bit of `lanes` each float lane belongs to, per half; a lane is composited when it is set.
    const __m256i lane_bit0 =
        C == 2 ? _mm256_setr_epi32(1, 1, 2, 2, 4, 4, 8, 8) : _mm256_setr_epi32(1, 1, 1, 1, 2, 2, 2, 2);
    const __m256i lane_bit1 =
        C == 2 ? _mm256_setr_epi32(16, 16, 32, 32, 64, 64, 128, 128) : _mm256_setr_epi32(4, 4, 4, 4, 8, 8, 8, 8);
    const __m256i ll = _mm256_set1_epi32(int(lanes));
    __m256 smp[2], res[2];
    for (int h = 0; h < 2; ++h) {
      const int o = 8 * h;
      __m256 s;
      if constexpr (kUsesA) {
        s = _mm256_mul_ps(war, _mm256_loadu_ps(a + C + o));
        if constexpr (kReach) s = _mm256_fmadd_ps(wal, _mm256_loadu_ps(a + o), s);
        if constexpr (kReach) s = _mm256_fmadd_ps(wbl, _mm256_loadu_ps(b + o), s);
        s = _mm256_fmadd_ps(wbr, _mm256_loadu_ps(b + C + o), s);
      } else if constexpr (kReach) {
        s = _mm256_fmadd_ps(wbr, _mm256_loadu_ps(b + C + o), _mm256_mul_ps(wbl, _mm256_loadu_ps(b + o)));
      } else {
        s = _mm256_mul_ps(wbr, _mm256_loadu_ps(b + C + o));
      }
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
      const __m256i bit = h == 0 ? lane_bit0 : lane_bit1;
      const __m256 in = _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_and_si256(ll, bit), bit));
      res[h] = _mm256_blendv_ps(acc, blended, in);
      _mm256_storeu_ps(px + o, res[h]);
      smp[h] = s;
    }
    composited += unsigned(__builtin_popcount(alpha_bits<_CMP_GT_OQ>(smp[0], smp[1], _mm256_setzero_ps()) & lanes));
    return alpha_bits<_CMP_GE_OQ>(res[0], res[1], _mm256_set1_ps(ert)) & lanes;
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

  template <bool kUsesA = true, bool kReach = true>  // (all four taps on every variant here)
  inline uint64_t operator()(float* px, const float* a, const float* b, unsigned lanes) {
    const v16f al = load_vec<v16f>(a), ar = load_vec<v16f>(a + C);
    const v16f bl = load_vec<v16f>(b), br = load_vec<v16f>(b + C);
    const v16f sample = w_al * al + w_ar * ar + w_bl * bl + w_br * br;
    const v16f acc = load_vec<v16f>(px);
    v16f blended;
    if constexpr (Op == SampleOp::over) blended = acc + (1.0f - PB::splat_alpha(acc)) * sample;  // I += (1 - I_alpha) S
    else if constexpr (Op == SampleOp::max) blended = acc < sample ? sample : acc;               // I = max(I, S)
    else blended = acc + sample;                                                                  // I += S
    const v16i lane_bit = (v16i{} + 1) << PB::pixel_of_lane();  // the bit of `lanes` of each float lane
    const v16f result = ((v16i{} + int(lanes)) & lane_bit) != 0 ? blended : acc;
    store_vec(px, result);
    const pi in = (((pi{} + int(lanes)) >> PB::iota()) & 1) != 0;
    composited += in & (PB::alphas(sample) > 0.0f);
    return lane_bits(in & (PB::alphas(result) >= ert));
  }
};
#endif

// The window's last m < P pixels of a row: the same block through a copy, so
// no load or store leaves the row (the scratch slots are padded for the
// block). Out of line: the row loop then keeps its registers and stack frame.
template <bool kUsesA, bool kReach, int C, SampleOp Op>
__attribute__((noinline)) uint64_t last_block(BlockCompositor<C, Op>& blk, float* row, const float* a, const float* b,
                                              int m, unsigned lanes) {
  alignas(64) float px[16] = {};
  std::memcpy(px, row, size_t(m) * C * sizeof(float));
  const uint64_t turned = blk.template operator()<kUsesA, kReach>(px, a, b, lanes);
  std::memcpy(row, px, size_t(m) * C * sizeof(float));
  return turned;
}

// Composites row v from its fetched lines A (line v-jo-1, used when fv > 0)
// and B (line v-jo): the open pixels with a fetched tap, found a word (64
// pixels) at a time. Pixel x reads slots x (weight fu) and x + 1 (1 - fu), so
// it is reached when slot x + 1 was written, or slot x with fu > 0 (`reach`).
// Those are the open pixels of the lines' runs' spans [b + io, e + io + reach)
// (a run's open pixels have their taps fetched): the rest would composite a
// zero sample. Each block of P pixels holding such a pixel is composited with
// those pixels' lanes, and the pixels turning opaque leave the open bits.
// One variant per (A used, fu > 0), so the word loop tests neither. Grey rows are inlined into the
// slice loop (composite_row below): a row composites a few pixels (y36: 9.3 k rows of 5.5 pixels a
// view), and the call's set-up and spills cost as much as a block (1.6% of y36's instructions).
// Colour rows keep the call, as before (inlined too, bench_volpack's rows moved within the host's noise).
template <int C, SampleOp Op, bool kUsesA, bool kReach>
__attribute__((always_inline)) inline void composite_row_body(float* row, uint64_t* open, int width,
                                                              const FetchedLine* a, const FetchedLine& b,
                                                              BlockCompositor<C, Op>& blk_out, uint64_t* skipped,
                                                              int32_t* written_lo, int32_t* written_hi) {
  constexpr int P = PixelBlock<C>::P;
  constexpr uint64_t kBlock = (uint64_t(1) << P) - 1;
  int lo = b.word_lo, hi = b.word_hi;
  if (kUsesA) lo = std::min(lo, a->word_lo), hi = std::max(hi, a->word_hi);
  if (lo > hi) return;
  if (lo > 0 && ((b.fetched[lo] | (kUsesA ? a->fetched[lo] : 0)) & 1)) --lo;  // pixel 64 lo - 1 reads slot 64 lo
  hi = std::min(hi, width >> 6);  // the word of pixel `width` (the sentinel: not a pixel)
  if (written_lo) {  // the blocks below lie in these words
    *written_lo = std::min(*written_lo, 64 * lo);
    *written_hi = std::max(*written_hi, std::min(64 * hi + 64, width));
  }
  BlockCompositor<C, Op> blk = blk_out;  // weights and counters in registers
  const float* const sa = kUsesA ? a->slots : b.slots;  // A's taps (weight 0 when fv = 0: any line's slots)
  uint64_t hidden = 0;                   // reached pixels already opaque
  for (int w = lo; w <= hi; ++w) {
    uint64_t here = b.fetched[w], next = b.fetched[w + 1];  // slots 64 w .. 64 w + 63, and the next word's
    if (kUsesA) here |= a->fetched[w], next |= a->fetched[w + 1];
    uint64_t reached = (here >> 1) | (next << 63);
    if (kReach) reached |= here;
    if (reached == 0) continue;  // a word between two spans
    const uint64_t o = open[w];  // with the sentinel at `width`, which the last block leaves out
    hidden += uint64_t(__builtin_popcountll(reached & ~o));
    uint64_t todo = reached & o, opaque = 0;
    while (todo) {
      const int g = __builtin_ctzll(todo) / P * P;  // the block's first pixel in the word
      unsigned lanes = unsigned((todo >> g) & kBlock);
      todo &= ~(kBlock << g);
      const int x = 64 * w + g;
      uint64_t turned;
      if (x + P <= width) {
        turned = blk.template operator()<kUsesA, kReach>(row + size_t(x) * C, sa + size_t(x) * C,
                                                         b.slots + size_t(x) * C, lanes);
      } else {
        lanes &= (1u << (width - x)) - 1;  // not the sentinel
        if (lanes == 0) continue;
        turned = last_block<kUsesA, kReach>(blk, row + size_t(x) * C, sa + size_t(x) * C, b.slots + size_t(x) * C,
                                            width - x, lanes);
      }
      opaque |= turned << g;
    }
    open[w] = o & ~opaque;
  }
  *skipped += hidden;
  blk_out = blk;
}

template <int C, SampleOp Op, bool kUsesA, bool kReach>
__attribute__((noinline)) void composite_row_call(float* row, uint64_t* open, int width, const FetchedLine* a,
                                                  const FetchedLine& b, BlockCompositor<C, Op>& blk,
                                                  uint64_t* skipped, int32_t* written_lo, int32_t* written_hi) {
  composite_row_body<C, Op, kUsesA, kReach>(row, open, width, a, b, blk, skipped, written_lo, written_hi);
}

template <int C, SampleOp Op, bool kUsesA, bool kReach>
__attribute__((always_inline)) inline void composite_row(float* row, uint64_t* open, int width, const FetchedLine* a,
                                                         const FetchedLine& b, BlockCompositor<C, Op>& blk,
                                                         uint64_t* skipped, int32_t* written_lo, int32_t* written_hi) {
  if constexpr (C == 2)
    composite_row_body<C, Op, kUsesA, kReach>(row, open, width, a, b, blk, skipped, written_lo, written_hi);
  else
    composite_row_call<C, Op, kUsesA, kReach>(row, open, width, a, b, blk, skipped, written_lo, written_hi);
}

// Rows straight from the voxel runs (the sparse case: an opaque surface; y36 composites 5.6
// pixels a row). Each open pixel a run reaches reads its four taps from the runs themselves,
// through one cursor per line, with no scratch line, bits or clearing; a tap outside every run
// is the transparent record (zero, as an unfetched slot of the lines above). The sample is the
// same chain of fused multiply-adds as BlockCompositor's, lane by lane, so each pixel gets the
// bits the block path gives it, and the two paths can be mixed slice by slice.
#if defined(__AVX2__) && defined(__FMA__)
#define SW_DIRECT_ROWS 1
// A slice whose rows composited at most this many pixels each (samples of non-zero alpha) hands
// the next slice to the direct rows. y36 in callgrind, with the pairs and per-slice row loops:
// 9.16 M instructions a view at 8, 9.02 M at 16, 9.03 M at 32 and above; CPU time 35.4 -> 33.9 ms
// for 36 views at 16 (before them, 8 was best: 11.02 M at 4, 11.07 M at 8, 11.14 M at 16).
constexpr uint64_t kDirectPixels = 16;

// One line's runs, one at a time in slots (slot s of the line feeds pixels s - 1 and s): a run
// of slots [bs, es) reaches pixels [bs - 1, es - 1), and es - 1 too when fu > 0 (kReach). Runs
// that abut (none from encode_rle, whose runs are apart by kRunGapMerge at least) and whose
// records follow each other are taken as one.
template <class Voxel, bool kReach>
struct RunCursor {
  const Run* r;                   // the current run
  const Run* end;
  // Its pixels [fp, pe): fp = bs - 1 and pe = es - 1 (es when kReach) for its slots [bs, es);
  // no run left: INT_MAX - 1 and INT_MAX - (kReach ? 0 : 1).
  int fp = INT_MAX - 1, pe = INT_MAX - (kReach ? 0 : 1);
  const Voxel* vx = nullptr;      // record of slot s in it: vx + s

  RunCursor(const Run* r_, const Run* end_, int soi, const Voxel* voxels) : r(r_), end(end_) { load(soi, voxels); }
  inline void load(int soi, const Voxel* voxels) {
    if (r < end) {
      fp = r->begin + soi - 1;
      vx = voxels + (ptrdiff_t(r->data) - r->begin - soi);
      while (r + 1 < end && r[1].begin == r->end && r[1].data == r->data + uint32_t(r->end - r->begin)) ++r;
      pe = r->end + soi - (kReach ? 0 : 1);
    } else {
      fp = INT_MAX - 1, pe = INT_MAX - (kReach ? 0 : 1);
    }
  }
  inline int first_pixel() const { return fp; }
  inline int pixel_end() const { return pe; }
  // On to the first run whose pixels end past x.
  inline void pass(int x, int soi, const Voxel* voxels) {
    while (pe <= x) ++r, load(soi, voxels);
  }
  // The records of slots x and x + 1, or `zero` outside the run (x below pixel_end()).
  inline const Voxel* left(int x, const Voxel* zero) const { return x > fp ? vx + x : zero; }
  inline const Voxel* right(int x, const Voxel* zero) const {
    return x >= fp && x + 1 < pe + (kReach ? 0 : 1) ? vx + x + 1 : zero;
  }
  // right(x) for x below pixel_end() (so slot x + 1 is below es unless kReach).
  inline const Voxel* right_in(int x, const Voxel* zero) const {
    return x >= fp && (!kReach || x + 1 < pe) ? vx + x + 1 : zero;
  }
  // right(x) and right(x + 1) for x + 1 below pixel_end(): mostly both slots in the run.
  inline void right_pair(int x, const Voxel* zero, const Voxel** r0, const Voxel** r1) const {
    *r0 = x >= fp ? vx + x + 1 : zero;
    *r1 = x + 1 >= fp && (!kReach || x + 2 < pe) ? vx + x + 2 : zero;
  }
};

// One record's premultiplied, corrected sample in the low C lanes: what VoxelFetch::stretch writes.
template <class Voxel, int C>
inline __m128 tap_sample(const VoxelFetch<Voxel, C>& fetch, const Voxel* v) {
  if constexpr (std::is_same_v<Voxel, VoxelShaded> && C == 2) {
    const float* e = fetch.table + size_t(v->cls) * 2;
    const float* sh = fetch.shade + size_t(v->normal) * 2;
    const float a = e[1];
    return _mm_unpacklo_ps(_mm_set_ss(std::fma(e[0], sh[0], sh[1] * a)), _mm_set_ss(a));
  } else {
    alignas(16) float t[4] = {};
    store_sample<C>(t, fetch(*v));
    return _mm_load_ps(t);
  }
}

// Grey shaded records' samples from the class table `tbl` and shade table `shd`: each record's
// two lanes are what tap_sample gives it (the lit lane is fma(L, diffuse, specular * alpha), lane
// by lane). tap_one: {S, a} in lanes 0-1; tap_pair: {S0, a0, S1, a1}.
inline __m128 tap_lanes(__m128 e, __m128 sh) {
  const __m128 lit = _mm_fmadd_ps(e, _mm_moveldup_ps(sh), _mm_mul_ps(_mm_movehdup_ps(sh), _mm_movehdup_ps(e)));
  return _mm_blend_ps(lit, e, 0xa);  // alphas unchanged
}
inline __m128 load2(const float* p) { return _mm_castpd_ps(_mm_load_sd(reinterpret_cast<const double*>(p))); }
inline __m128 load2_high(__m128 lo, const float* p) { return _mm_loadh_pi(lo, reinterpret_cast<const __m64*>(p)); }
inline __m128 tap_one(const float* tbl, const float* shd, const VoxelShaded* v) {
  return tap_lanes(load2(tbl + size_t(v->cls) * 2), load2(shd + size_t(v->normal) * 2));
}
inline __m128 tap_pair(const float* tbl, const float* shd, const VoxelShaded* v0, const VoxelShaded* v1) {
  return tap_lanes(load2_high(load2(tbl + size_t(v0->cls) * 2), tbl + size_t(v1->cls) * 2),
                   load2_high(load2(shd + size_t(v0->normal) * 2), shd + size_t(v1->normal) * 2));
}
template <class Voxel, int C>
inline const float* shade_of(const VoxelFetch<Voxel, C>& fetch) {
  if constexpr (std::is_same_v<Voxel, VoxelShaded>) return fetch.shade;
  else return nullptr;
}

template <int C>
inline __m128 load_pixel(const float* p) {
  if constexpr (C == 2) return _mm_castpd_ps(_mm_load_sd(reinterpret_cast<const double*>(p)));
  else return _mm_loadu_ps(p);
}
template <int C>
inline void store_pixel(float* p, __m128 x) {
  if constexpr (C == 2) _mm_store_sd(reinterpret_cast<double*>(p), _mm_castps_pd(x));
  else _mm_storeu_ps(p, x);
}
// The alpha (lane C - 1) in lane 0.
template <int C>
inline __m128 alpha_lane(__m128 x) {
  if constexpr (C == 2) return _mm_movehdup_ps(x);
  else return _mm_shuffle_ps(x, x, 0xff);
}

// The sample from its four taps (lines A and B, slots x and x + 1) in the one fma order every
// path keeps, so the direct rows, their pairs and the blocks give the same bits.
template <bool kUsesA, bool kReach>
inline __m128 weigh_taps(__m128 wal, __m128 war, __m128 wbl, __m128 wbr, __m128 al, __m128 ar, __m128 bl,
                         __m128 br) {
  if constexpr (kUsesA) {
    __m128 s = _mm_mul_ps(war, ar);
    if constexpr (kReach) s = _mm_fmadd_ps(wal, al, s);
    if constexpr (kReach) s = _mm_fmadd_ps(wbl, bl, s);
    return _mm_fmadd_ps(wbr, br, s);
  } else if constexpr (kReach) {
    return _mm_fmadd_ps(wbr, br, _mm_mul_ps(wbl, bl));
  } else {
    return _mm_mul_ps(wbr, br);
  }
}

// A row's first open pixel in [x0, x1), or x1 when there is none (0 <= x0 < x1 <= width).
inline int first_open(const uint64_t* open, int x0, int x1) {
  int w = x0 >> 6;
  const int w1 = (x1 - 1) >> 6;
  uint64_t word = open[w] & (~uint64_t(0) << (x0 & 63));
  while (word == 0) {
    if (w == w1) return x1;
    word = open[++w];
  }
  return std::min(64 * w + __builtin_ctzll(word), x1);
}

// The pixels [*p0_out, *x_hi_out) the lines' runs reach from the first open one: false when
// none of them is open (the row has nothing to do). Inlined into the slice loop: about a third
// of y36's direct rows stop here.
template <bool kUsesA, bool kReach>
__attribute__((always_inline)) inline bool direct_row_reach(const uint64_t* open, int width, const Run* a,
                                                            const Run* a_end, const Run* b, const Run* b_end,
                                                            int soi, int* p0_out, int* x_hi_out) {
  int x_lo = INT_MAX, x_hi = INT_MIN;
  if (kUsesA && a < a_end) x_lo = a->begin, x_hi = a_end[-1].end;
  if (b < b_end) x_lo = std::min(x_lo, b->begin), x_hi = std::max(x_hi, b_end[-1].end);
  x_lo = std::max(x_lo + soi - 1, 0);
  x_hi = std::min(x_hi + soi - (kReach ? 0 : 1), width);
  if (x_lo >= x_hi) return false;
  *p0_out = first_open(open, x_lo, x_hi), *x_hi_out = x_hi;
  return *p0_out < x_hi;
}

// Composites row v from the runs of its lines A ([a, a_end), weight fv; unused when !kUsesA)
// and B ([b, b_end)): the open pixels the runs reach (in [p_first, x_hi), p_first open: direct_row_reach), each
// once, pixel x reading slots x (left, weight fu) and x + 1. Returns the pixels composited with a
// non-zero sample alpha.
template <class Voxel, int C, SampleOp Op, bool kUsesA, bool kReach, bool kOneByOne>
uint64_t composite_row_direct(float* row, uint64_t* open, int width, const Run* a, const Run* a_end, const Run* b,
                              const Run* b_end, int soi, const Voxel* voxels, const Voxel* zero,
                              const VoxelFetch<Voxel, C>& fetch, const BlockCompositor<C, Op>& wt, uint64_t* skipped,
                              int32_t* written_lo, int32_t* written_hi, int p_first, int x_hi) {
  if (!kUsesA) a_end = a;
  RunCursor<Voxel, kReach> ca(a, a_end, soi, voxels), cb(b, b_end, soi, voxels);
  const __m128 wal = _mm_set1_ps(wt.w_al), war = _mm_set1_ps(wt.w_ar);
  const __m128 wbl = _mm_set1_ps(wt.w_bl), wbr = _mm_set1_ps(wt.w_br);
  const __m128 one = _mm_set1_ps(1.0f), ertv = _mm_set_ss(wt.ert), zerov = _mm_setzero_ps();
  // Grey shaded rows take two neighbouring open pixels at a time (y36: most pixels have an open
  // neighbour) unless kOneByOne (CompositeStats::direct_pairs 0: the tests compare both).
  constexpr bool kPairs = !kOneByOne && C == 2 && Op == SampleOp::over && std::is_same_v<Voxel, VoxelShaded>;
  const __m128 ert4 = _mm_set1_ps(wt.ert);
  const float* const tbl = fetch.table;  // in locals: the pixel stores cannot alias them
  const float* const shd = shade_of(fetch);
  (void)ert4, (void)tbl, (void)shd;
  uint64_t composited = 0, hidden = 0;
  int lo = INT_MAX, hi = INT_MIN;  // pixels written
  __m128 a_next = zerov, b_next = zerov;  // right taps of pixel `prev`
  int prev = INT_MIN;
  int p0 = p_first;  // the first open pixel not yet taken
  while (p0 < x_hi) {
    // The runs whose pixels end past p0: the next open pixel they reach, or the span they reach from p0.
    if (kUsesA) ca.pass(p0, soi, voxels);
    cb.pass(p0, soi, voxels);
    const int start = std::min(ca.first_pixel(), cb.first_pixel());
    if (start > p0) {
      if (start >= x_hi) break;
      p0 = next_set_bit(open, start);
      continue;
    }
    const int p1 = std::min(std::max(ca.first_pixel() <= p0 ? ca.pixel_end() : p0,
                                     cb.first_pixel() <= p0 ? cb.pixel_end() : p0), x_hi);
    if (lo == INT_MAX) lo = p0;
    hi = p1;
    // Words p0 >> 6 .. (p1 - 1) >> 6, each masked to the span [p0, p1).
    const int w_last = (p1 - 1) >> 6;
    uint64_t m = ~uint64_t(0) << (p0 & 63);
    for (int w = p0 >> 6;; ++w, m = ~uint64_t(0)) {
      if (w == w_last) m &= ~uint64_t(0) >> (63 - ((p1 - 1) & 63));
      const uint64_t o = open[w];
      hidden += uint64_t(__builtin_popcountll(m & ~o));
      uint64_t todo = m & o, opaque = 0;
      while (todo) {
        const int bit = __builtin_ctzll(todo);
        todo &= todo - 1;
        const int x = 64 * w + bit;
        if (kUsesA && x >= ca.pixel_end()) ca.pass(x, soi, voxels);
        if (x >= cb.pixel_end()) cb.pass(x, soi, voxels);
        if constexpr (kPairs) {
          // Pixels x and x + 1 both open, in the same runs: one vector for both, lane by lane the
          // pixels' own chains (the taps of tap_pair, the same fma order, the same over).
          if (((todo >> bit) & 2) != 0 && x + 1 < cb.pixel_end() && (!kUsesA || x + 1 < ca.pixel_end())) {
            todo &= todo - 1;
            __m128 al = zerov, bl = zerov, ar = zerov;
            const Voxel *ar0 = zero, *ar1 = zero, *br0, *br1;
            if (kUsesA) ca.right_pair(x, zero, &ar0, &ar1);
            cb.right_pair(x, zero, &br0, &br1);
            if (kUsesA) ar = tap_pair(tbl, shd, ar0, ar1);
            const __m128 br = tap_pair(tbl, shd, br0, br1);
            if (kReach) {
              // Pixel x + 1's left taps are pixel x's right ones (slot x + 1).
              __m128 al0 = zerov, bl0 = zerov;
              if (x == prev + 1) {
                al0 = a_next, bl0 = b_next;
              } else {
                if (kUsesA) al0 = tap_one(tbl, shd, ca.left(x, zero));
                bl0 = tap_one(tbl, shd, cb.left(x, zero));
              }
              if (kUsesA) al = _mm_movelh_ps(al0, ar);
              bl = _mm_movelh_ps(bl0, br);
              a_next = _mm_movehl_ps(ar, ar), b_next = _mm_movehl_ps(br, br), prev = x + 1;
            }
            const __m128 smp = weigh_taps<kUsesA, kReach>(wal, war, wbl, wbr, al, ar, bl, br);
            float* const px = row + size_t(x) * C;
            const __m128 acc = _mm_loadu_ps(px);
            const __m128 blended = _mm_fmadd_ps(_mm_sub_ps(one, _mm_movehdup_ps(acc)), smp, acc);
            _mm_storeu_ps(px, blended);
            // The alpha lanes 1 and 3 are the sign halves of the two doubles: movemask_pd gives
            // pixel x's bit in bit 0 and pixel x + 1's in bit 1.
            const unsigned lit = unsigned(_mm_movemask_pd(_mm_castps_pd(_mm_cmp_ps(smp, zerov, _CMP_GT_OQ))));
            const unsigned full = unsigned(_mm_movemask_pd(_mm_castps_pd(_mm_cmp_ps(blended, ert4, _CMP_GE_OQ))));
            composited += unsigned(__builtin_popcount(lit));
            opaque |= uint64_t(full) << bit;
            continue;
          }
        }
        __m128 al = zerov, bl = zerov, ar = zerov;
        if (kReach) {
          if (x == prev + 1) {
            al = a_next, bl = b_next;
          } else {
            if (kUsesA) al = tap_sample<Voxel, C>(fetch, ca.left(x, zero));
            bl = tap_sample<Voxel, C>(fetch, cb.left(x, zero));
          }
        }
        if (kUsesA) ar = tap_sample<Voxel, C>(fetch, ca.right_in(x, zero));
        const __m128 br = tap_sample<Voxel, C>(fetch, cb.right_in(x, zero));
        if (kReach) a_next = ar, b_next = br, prev = x;
        const __m128 smp = weigh_taps<kUsesA, kReach>(wal, war, wbl, wbr, al, ar, bl, br);
        float* const px = row + size_t(x) * C;
        const __m128 acc = load_pixel<C>(px);
        __m128 blended;
        if constexpr (Op == SampleOp::over) {
          blended = _mm_fmadd_ps(_mm_sub_ps(one, alpha_lane<C>(acc)), smp, acc);
        } else if constexpr (Op == SampleOp::max) {
          blended = _mm_blendv_ps(acc, smp, _mm_cmp_ps(acc, smp, _CMP_LT_OQ));
        } else {
          blended = _mm_add_ps(acc, smp);
        }
        store_pixel<C>(px, blended);
        composited += unsigned(_mm_comigt_ss(alpha_lane<C>(smp), zerov));
        opaque |= uint64_t(unsigned(_mm_comige_ss(alpha_lane<C>(blended), ertv))) << bit;
      }
      open[w] = o & ~opaque;
      if (w == w_last) break;
    }
    p0 = next_set_bit(open, p1);
  }
  *skipped += hidden;
  if (written_lo && lo < hi) {
    *written_lo = std::min(*written_lo, lo);
    *written_hi = std::max(*written_hi, hi);
  }
  return composited;
}

// What a slice's direct rows share (composite_impl's locals).
template <class Voxel, int C, SampleOp Op>
struct DirectSlice {
  const Run* runs;
  const uint32_t* slice_runs;  // line j's runs: runs + slice_runs[j] .. runs + slice_runs[j + 1] (j in [j0, j1))
  const Voxel* voxels;
  const Voxel* zero;
  const VoxelFetch<Voxel, C>* fetch;
  const BlockCompositor<C, Op>* weights;
  IntermediateImage* img;
  int32_t *written_lo, *written_hi;  // nullptr: not kept
  uint64_t* skipped;
  int j0, j1, jo, v_lo, width, soi;
  size_t row_words;
};

// Rows [row_lo, row_hi) of one slice straight from the runs, one variant for the whole slice.
// Returns the pixels composited; *rows_out grows by the rows with a run in either line.
template <class Voxel, int C, SampleOp Op, bool kUsesA, bool kReach, bool kOneByOne>
__attribute__((noinline)) uint64_t direct_slice(const DirectSlice<Voxel, C, Op>& s, int row_lo, int row_hi,
                                                uint64_t* rows_out) {
  const Run* const runs = s.runs;
  const uint32_t* const sr = s.slice_runs;
  uint64_t rows = 0, pixels = 0;
  // Row v reads lines B = v - jo and A = B - 1 (row v - 1's B). The caller's rows keep
  // j0 <= B <= j1 (B = j1 only in the last row, when fv > 0), so A < j1 always and
  // B >= j0 always: one test a line, and each line's run range loaded once.
  int jb = row_lo - s.jo;
  uint32_t b_first = sr[jb];  // jb <= j1: sr[j1] is line j1 - 1's end
  const Run *next_a0 = runs, *next_a1 = runs;
  if (kUsesA && jb - 1 >= s.j0) next_a0 = runs + sr[jb - 1], next_a1 = runs + b_first;
  for (int v = row_lo; v < row_hi; ++v, ++jb) {
    const Run *a0 = next_a0, *a1 = next_a1, *b0 = runs, *b1 = runs;
    if (jb < s.j1) {
      const uint32_t b_end = sr[jb + 1];
      b0 = runs + b_first, b1 = runs + b_end;
      b_first = b_end;
    }
    if (kUsesA) next_a0 = b0, next_a1 = b1;
    if (b0 == b1 && a0 == a1) continue;
    ++rows;
    uint64_t* const open = s.img->open_bits.data() + size_t(v - s.v_lo) * s.row_words;
    int p_first, x_hi;
    if (!direct_row_reach<kUsesA, kReach>(open, s.width, a0, a1, b0, b1, s.soi, &p_first, &x_hi)) continue;
    float* const row = s.img->row(v - s.v_lo);
    int32_t* const lo = s.written_lo ? s.written_lo + (v - s.v_lo) : nullptr;
    int32_t* const hi = s.written_hi ? s.written_hi + (v - s.v_lo) : nullptr;
    pixels += composite_row_direct<Voxel, C, Op, kUsesA, kReach, kOneByOne>(
        row, open, s.width, a0, a1, b0, b1, s.soi, s.voxels, s.zero, *s.fetch, *s.weights, s.skipped, lo, hi, p_first,
        x_hi);
  }
  *rows_out += rows;
  return pixels;
}
#endif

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
  // Where the rows are written, when the caller asks (nullptr: not kept).
  RowSpans* const written = stats ? stats->written : nullptr;
  if (written && written->lo.size() != size_t(img.height))
    throw std::invalid_argument("composite_slices: CompositeStats::written is not sized to the image's rows");
  int32_t* const written_lo = written ? written->lo.data() : nullptr;
  int32_t* const written_hi = written ? written->hi.data() : nullptr;

  // Scratch: three fetched lines (zero outside what they hold) and their
  // bits; sized per call, reused across calls (buffers only grow).
  thread_local std::vector<float> slot_store;
  thread_local std::vector<uint64_t> bit_store;
  thread_local FetchedLine lines[3];
  const size_t line_floats = (size_t(width) + 1 + P + 15) / 16 * 16 * C;  // multiple of 16 floats
  if (slot_store.size() < 3 * line_floats + 16) slot_store.resize(3 * line_floats + 16, 0.0f);
  const size_t line_words = size_t(img.open_words());  // slots [0, width] and a word past them
  if (bit_store.size() < 3 * line_words) bit_store.resize(3 * line_words, 0);
  float* base = slot_store.data();
  base += (16 - (reinterpret_cast<uintptr_t>(base) / sizeof(float)) % 16) % 16;  // 64-byte aligned
  for (int l = 0; l < 3; ++l) {
    lines[l].slots = base + l * line_floats;
    lines[l].fetched = bit_store.data() + l * line_words;
  }

  const size_t row_words = size_t(img.open_words());
  auto open_row = [&](int v) { return img.open_bits.data() + size_t(v - v_lo) * row_words; };  // row v's open bits

  BlockCompositor<C, Op> blk{};
  blk.ert = ert;
  uint64_t direct_composited = 0;  // pixels composited by rows taken straight from the runs
#ifdef SW_DIRECT_ROWS
  // A slice's rows go straight from the runs when the slice before it composited few pixels a row;
  // shaded records only: unshaded ones (mrbrain, grey) ran 5% slower with them (CPU time, 512, ERT 0.95).
  constexpr bool kDirect = std::is_same_v<Voxel, VoxelShaded>;
  const int force = stats ? stats->direct_rows : -1;
  const bool pairs = !stats || stats->direct_pairs;
  bool direct = kDirect && force != 0;
  Voxel zero_record{};
  zero_record.cls = tables.transparent_class;
  if constexpr (std::is_same_v<Voxel, VoxelShaded>) zero_record.normal = kNoNormal;
#endif
  for_each_slice(rle, f, k_begin, k_end,
                 [&](int k, const ViewFactorization::Shift& sh, const float w[4]) SW_INLINE {
    const int io = sh.io, jo = sh.jo;
    const float fu = sh.fu, fv = sh.fv;
    const bool reach = fu > 0;  // pixel x also reads slot x (left tap) with a non-zero weight
    // Rows this slice reaches: line j feeds v = j + jo (and j + jo + 1 when
    // fv > 0), for the lines [j0, j1) between the slice's first and last line
    // with a run (a slice of an opaque object has empty lines above and below it).
    int j0 = 0, j1 = 0;
    nonempty_lines(rle, k, &j0, &j1);
    const int row_lo = std::max(v_lo, j0 + jo);
    const int row_hi = std::min(v_hi, j1 + jo + (fv > 0 ? 1 : 0));
    if (row_lo >= row_hi) return;
    // Bilinear weights: A = line v-jo-1 (weight fv), B = line v-jo (1-fv); l = i-1, r = i.
    blk.w_al = w[0], blk.w_ar = w[1], blk.w_bl = w[2], blk.w_br = w[3];
    // Line j's runs are line_runs[j] .. line_runs[j + 1] of this slice (j in [j0, j1)).
    const uint32_t* const slice_runs = rle.line_runs.data() + rle.line_index(j0, k) - j0;
    const int slot_of_i = io - u_lo + 1;  // a line's slot s holds voxel i = s - slot_of_i
    // Row w is composited by this slice and still has an open pixel.
    auto row_open = [&](int w) { return w >= row_lo && w < row_hi && next_set_bit(open_row(w), 0) < width; };
    // Fetches line w - jo (B of row w, A of row w + 1) where it has runs and those rows need it.
    auto fetch_for = [&](int w, FetchedLine* into) {
      const int j = w - jo;
      if (j < j0 || j >= j1 || slice_runs[j] == slice_runs[j + 1]) return;
      const bool as_b = row_open(w), as_a = fv > 0 && row_open(w + 1);
      if (!as_b && !as_a) return;
      const uint64_t* o0 = open_row(as_b ? w : w + 1);
      const uint64_t* o1 = open_row(as_a ? w + 1 : w);
      fetch_line(rle, size_t(slice_runs + j - rle.line_runs.data()), fetch, slot_of_i, width, o0, o1, into);
    };
#ifdef SW_DIRECT_ROWS
    if (direct) {
      // The slice's rows in one loop per variant (A used, fu > 0, pairs), chosen once a slice.
      DirectSlice<Voxel, C, Op> ds{rle.runs.data(), slice_runs, rle.voxels.data(), &zero_record, &fetch, &blk,
                                   &img, written_lo, written_hi, &skipped, j0, j1, jo, v_lo, width, slot_of_i,
                                   row_words};
      uint64_t rows = 0, pixels = 0;
      auto run = [&](auto uses_a, auto reaches) {
        constexpr bool kA = decltype(uses_a)::value, kR = decltype(reaches)::value;
        pixels = pairs ? direct_slice<Voxel, C, Op, kA, kR, false>(ds, row_lo, row_hi, &rows)
                       : direct_slice<Voxel, C, Op, kA, kR, true>(ds, row_lo, row_hi, &rows);
      };
      if (fv > 0 && reach) run(std::true_type{}, std::true_type{});
      else if (fv > 0) run(std::true_type{}, std::false_type{});
      else if (reach) run(std::false_type{}, std::true_type{});
      else run(std::false_type{}, std::false_type{});
      direct_composited += pixels;
      direct = kDirect && (force == 1 || (force == -1 && pixels <= kDirectPixels * rows));
      return;
    }
    const uint64_t composited_before = blk.composited_count();
    uint64_t rows = 0;
#endif
    // Three lines in flight: A and B of row v, and B of row v + 1, fetched
    // one row ahead so its stores have drained before the blend reads them.
    FetchedLine* a = &lines[0];  // line v-jo-1
    FetchedLine* b = &lines[1];  // line v-jo
    FetchedLine* c = &lines[2];  // line v-jo+1
    fetch_for(row_lo - 1, a);
    fetch_for(row_lo, b);
    for (int v = row_lo; v < row_hi; ++v) {
      if (v + 1 < row_hi) fetch_for(v + 1, c);
      if (b->word_hi >= 0 || (fv > 0 && a->word_hi >= 0)) {  // a line reaches the row
        float* const row = img.row(v - v_lo);
        uint64_t* const open = open_row(v);
        int32_t* const lo = written_lo ? written_lo + (v - v_lo) : nullptr;
        int32_t* const hi = written_hi ? written_hi + (v - v_lo) : nullptr;
        if (fv > 0 && reach) composite_row<C, Op, true, true>(row, open, width, a, *b, blk, &skipped, lo, hi);
        else if (fv > 0) composite_row<C, Op, true, false>(row, open, width, a, *b, blk, &skipped, lo, hi);
        else if (reach) composite_row<C, Op, false, true>(row, open, width, a, *b, blk, &skipped, lo, hi);
        else composite_row<C, Op, false, false>(row, open, width, a, *b, blk, &skipped, lo, hi);
#ifdef SW_DIRECT_ROWS
        ++rows;
#endif
      }
      if (a->word_hi >= 0) clear_line<C>(a);
      FetchedLine* done = a;
      a = b;
      b = c;
      c = done;
    }
    clear_line<C>(a);
    clear_line<C>(b);
#ifdef SW_DIRECT_ROWS
    const uint64_t pixels = blk.composited_count() - composited_before;
    direct = kDirect && (force == 1 || (force == -1 && pixels <= kDirectPixels * rows));
#endif
  });
  if (stats) {
    stats->voxels_composited += blk.composited_count() + direct_composited;
    stats->direct_composited += direct_composited;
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

bool composite_has_direct_rows() {
#ifdef SW_DIRECT_ROWS
  return true;
#else
  return false;
#endif
}

}  // namespace sw
