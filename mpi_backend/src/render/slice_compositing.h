// slice_compositing.h: front-to-back compositing of sheared, bilinearly resampled slices.
//
// For slice k with offsets (o_u, o_v) = (offset_u(k), offset_v(k)), io =
// floor(o_u), fu = o_u - io (likewise jo, fv), intermediate pixel (u, v)
// samples the four voxels
//     (u-io-1, v-jo-1) w = fu*fv        (u-io, v-jo-1) w = (1-fu)*fv
//     (u-io-1, v-jo)   w = fu*(1-fv)    (u-io, v-jo)   w = (1-fu)*(1-fv)
// of premultiplied, opacity-corrected voxel colours, and composites the
// sample S under the pixel I with the over operator, front to back:
//     I <- I + (1 - I_alpha) * S.
// Transparent voxel runs are never visited (the RLE skips them) and pixels
// whose alpha reached the early-termination threshold are jumped over.
#pragma once

#include <algorithm>
#include <cstdint>

#include "render/blend.h"
#include "render/classification.h"
#include "render/intermediate_image.h"
#include "render/rle.h"
#include "view/factorization.h"

namespace sw {

struct CompositeStats {
  uint64_t voxels_composited = 0;   // samples with non-zero alpha blended
  uint64_t opaque_skipped = 0;      // pixel visits saved by opaque-pixel links
  RowSpans* written = nullptr;       // when set (sized to the image's rows): grown to hold every pixel the
                                    // call writes (outside it the image is as it was)
  int direct_rows = -1;             // in: slices whose rows go straight from the runs (shaded records):
                                    // -1 chosen per slice, 0 none, 1 all (tests: both give the same bits)
  bool direct_pairs = true;         // in: direct rows of grey shaded records take two neighbouring open pixels
                                    // in one vector (false: one at a time; tests: both give the same bits)
  uint64_t direct_composited = 0;   // out: of voxels_composited, those blended by direct rows (tests: which
                                    // path ran; always 0 without composite_has_direct_rows())
};

// Calls slice(k, shift, w) for the slices of [k_begin, k_end) and of the encoding, front to back, with the slice's
// bilinear weights w of taps A[i-1], A[i], B[i-1], B[i] (slice_compositing's: A = line v-jo-1 with fv, B = line
// v-jo with 1-fv; left tap i-1 with fu; the weights of slice_compositing.h's sample). Every compositing loop
// walks the slices through it, its slice inlined (SW_INLINE): the loops' locals stay in registers.
#define SW_INLINE __attribute__((always_inline))
template <class Voxel, class Slice>
SW_INLINE inline void for_each_slice(const RleVolume<Voxel>& rle, const ViewFactorization& f, int k_begin, int k_end,
                                     Slice&& slice) {
  k_begin = std::max(k_begin, rle.k_begin);
  k_end = std::min(k_end, rle.k_end);
  for (int n = 0; n < f.nk; ++n) {
    const int k = f.slice_at(n);  // front to back
    if (k < k_begin || k >= k_end) continue;
    const ViewFactorization::Shift sh = f.shift(k);
    const float fu = sh.fu, fv = sh.fv;
    const float w[4] = {fv * fu, fv * (1 - fu), (1 - fv) * fu, (1 - fv) * (1 - fu)};
    slice(k, sh, w);
  }
}

// Whether this build composites rows straight from the runs (AVX2 and FMA: not a SW_PORTABLE build).
bool composite_has_direct_rows();

// Composites the slices k in [k_begin, k_end) of `rle` (in front-to-back
// order) into `image`, writing only inside the image's window. `image`
// must be reset with channels 2 for grey or 4 for colour. A projection mode
// (blend.h) takes unshaded records, projection tables and 2 channels, and
// merges each sample S into its pixel I by I = max(I, S) (mip, minip) or
// I += S (average) instead of `over`; a pixel is skipped once its second
// float reaches ert_threshold (blend_ert()).
template <class Voxel>
void composite_slices(const RleVolume<Voxel>& rle, const ViewFactorization& f, const FrameTables& tables,
                      float ert_threshold, int k_begin, int k_end, IntermediateImage& image, CompositeStats* stats,
                      BlendMode mode = BlendMode::composite);

extern template void composite_slices(const RleVolume<VoxelUnshaded>&, const ViewFactorization&, const FrameTables&,
                                      float, int, int, IntermediateImage&, CompositeStats*, BlendMode);
extern template void composite_slices(const RleVolume<VoxelShaded>&, const ViewFactorization&, const FrameTables&,
                                      float, int, int, IntermediateImage&, CompositeStats*, BlendMode);

}  // namespace sw
