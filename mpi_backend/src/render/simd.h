// simd.h: the small float vectors the hot loops hold pixels and samples in.
//
// GCC/Clang vector extensions (portable to any target they support): a grey
// sample (L, A) is a 2-lane vector, a colour sample (R, G, B, A) a 4-lane one,
// so loads, stores, the bilinear blend and the over operator are single
// instructions. Loads and stores go through memcpy of exactly the vector's
// size (a wider vector filled by a narrower copy would stall store forwarding).
#pragma once

#include <cstring>
#include <type_traits>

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

}  // namespace sw
