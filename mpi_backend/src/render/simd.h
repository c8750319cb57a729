// simd.h: the small float vectors the hot loops hold pixels and samples in.
//
// GCC/Clang vector extensions (portable to any target they support): a grey
// sample (L, A) is a 2-lane vector, a colour sample (R, G, B, A) a 4-lane one,
// so loads, stores, the bilinear blend and the over operator are single
// instructions. Loads and stores go through memcpy of exactly the vector's
// size (a wider vector filled by a narrower copy would stall store forwarding).
//
// The compositor also works on blocks of pixels: 16 floats (64 bytes, one
// AVX-512 register; two or four narrower ones elsewhere), i.e. 8 grey or 4
// colour pixels, with one int32 lane per pixel for the opaque-pixel links.
#pragma once

#include <cstdint>
#include <cstring>
#include <type_traits>

#if defined(__SSE__)
#include <immintrin.h>
#endif

namespace sw {

typedef float v4 __attribute__((vector_size(16)));
typedef float v2 __attribute__((vector_size(8)));

template <int C>
using sample_t = std::conditional_t<C == 4, v4, v2>;  // C = 2 (grey) or 4 (colour); alpha in lane C-1

template <int C>
inline sample_t<C> load_sample(const float* p) {
  sample_t<C> r;
  std::memcpy(&r, p, sizeof r);
  return r;
}

template <int C>
inline void store_sample(float* p, sample_t<C> x) {
  std::memcpy(p, &x, sizeof x);
}

// Pixel Block Definitions
typedef float v16f __attribute__((vector_size(64)));    // 16 floats: a block's channels
typedef int32_t v16i __attribute__((vector_size(64)));  // per-float lane masks
typedef float v8f __attribute__((vector_size(32)));
typedef int32_t v8i __attribute__((vector_size(32)));
typedef int32_t v4i __attribute__((vector_size(16)));

template <int C>
struct PixelBlock {
  static constexpr int P = 16 / C;                                // pixels per block
  using pf = std::conditional_t<C == 2, v8f, v4>;                 // one float per pixel
  using pi = std::conditional_t<C == 2, v8i, v4i>;                // one int32 per pixel (links, masks)

  static pi iota() {
    if constexpr (C == 2) return pi{0, 1, 2, 3, 4, 5, 6, 7};
    else return pi{0, 1, 2, 3};
  }
  // Every channel of a pixel set to its alpha.
  static v16f splat_alpha(v16f x) {
    if constexpr (C == 2) return __builtin_shufflevector(x, x, 1, 1, 3, 3, 5, 5, 7, 7, 9, 9, 11, 11, 13, 13, 15, 15);
    else return __builtin_shufflevector(x, x, 3, 3, 3, 3, 7, 7, 7, 7, 11, 11, 11, 11, 15, 15, 15, 15);
  }
  // The alphas, one lane per pixel.
  static pf alphas(v16f x) {
    if constexpr (C == 2) return __builtin_shufflevector(x, x, 1, 3, 5, 7, 9, 11, 13, 15);
    else return __builtin_shufflevector(x, x, 3, 7, 11, 15);
  }
  // For each of the 16 float lanes, the pixel it belongs to.
  static v16i pixel_of_lane() {
    if constexpr (C == 2) return v16i{0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7};
    else return v16i{0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3};
  }
};

template <class V>
inline V load_vec(const void* p) {
  V r;
  std::memcpy(&r, p, sizeof r);
  return r;
}
template <class V>
inline void store_vec(void* p, V x) {
  std::memcpy(p, &x, sizeof x);
}

// Bit l set when lane l of a mask (all ones or zero per lane) is set.
template <class M>
inline unsigned lane_bits(M m) {
#if defined(__AVX__)
  if constexpr (sizeof(M) == 32 && sizeof(m[0]) == 4) return unsigned(_mm256_movemask_ps((__m256)m));
#endif
#if defined(__SSE__)
  if constexpr (sizeof(M) == 16 && sizeof(m[0]) == 4) return unsigned(_mm_movemask_ps((__m128)m));
#endif
  unsigned bits = 0;
  for (unsigned l = 0; l < sizeof(M) / sizeof(m[0]); ++l) bits |= unsigned(m[l] != 0) << l;
  return bits;
}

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

// 64 bits of a row's bit array from bit p on (p >= 0; the array has a word past p's).
inline uint64_t bits_at(const uint64_t* w, int p) {
  const int i = p >> 6, s = p & 63;
  return (w[i] >> s) | ((w[i + 1] << 1) << (63 - s));
}

}  // namespace sw
