// post_classification.h: compositing that classifies each resampled sample (RenderOptions::classification
// post) instead of resampling classified voxels (pre, render/slice_compositing.h).
//
// Pre-classification (Lacroute's shear-warp) interpolates four premultiplied, classified voxels per
// intermediate pixel. On a sharp transfer function (CThead's opaque ct-bone ramp) that spreads each
// opaque voxel over its whole bilinear footprint: silhouettes and thin bone come out thicker and
// brighter than the iso-surface the reference cuts through the interpolated field (docs/quality.md).
// Here the same four taps, with the same per-slice weights, interpolate the scalar value instead
// (as its position on the class table's value axis) and the two shading terms of each tap's normal
// (interpolating the normals and looking the sample's up instead measured the same error, slower);
// the sample is then classified at that value and lit:
//     p = sum w_t pos(cls_t),  (d, s) = sum w_t shade(normal_t),
//     S = E(p) * d + alpha(p) * s   (alpha lane: alpha(p)),
// with E(p) the per-view premultiplied, opacity-corrected table entry interpolated linearly at p
// (exact between classes for integer data of at most kMaxClasses values; placed classes sit at every
// breakpoint, so the transfer function is linear between them too). S joins its pixel by `over`,
// front to back, with early termination as in slice_compositing.
//
// Transparent runs. A sample can be visible when none of its taps is (a value between two
// transparent ones), so the encoding keeps (post_visibility) every voxel whose class lies inside
// the hull [first, last] of the classes above min_opacity, in value order, and every voxel of such
// a voxel's 3x3 in-slice footprint (EncodeInput::keep_footprint). A sample is composited only when
// each tap of non-zero weight is stored; otherwise none of its taps is in the hull, each tap is
// below the first visible class or above the last, and when they are all on one side the sample is
// transparent exactly. (Taps on both sides, a cell stepping from below the visible values to above
// them, is the one case skipped; ct-bone's ramp reaches the largest value, so it has no such cell.)
//
// Applies to the composite blend mode without gradient opacity (post_classification_applies); the
// renderers fall back to pre-classification otherwise. Every renderer and rank calls this one loop,
// which computes each pixel by the same expression whatever window, strip or slice range it is given.
#pragma once

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "render/blend.h"
#include "render/classification.h"
#include "render/intermediate_image.h"
#include "render/rle.h"
#include "render/slice_compositing.h"
#include "view/factorization.h"

namespace sw {

// RenderOptions::classification (swrender --classification; not a request setting: the serial renderer only,
// the engine's modules do not hold the records; docs/quality.md: cthead 5.01 -> 3.995 at slice_samples 2 and
// ERT 0.99, with the gradients' magnitudes, at 1.43x the exact default's time with rows from the records).
enum class Classification { pre, post };

// Whether `table` can be post-classified for blend mode `m`: composite, one class per value (no gradient bins).
bool post_classification_applies(const ClassificationTable& table, BlendMode m);

// What the post-classified encoding keeps (see above): classes in the visible hull, and their footprints.
VoxelVisibility post_visibility(const ClassificationTable& table, float min_opacity);

// PostTables Definition: one view's tables for composite_slices_post.
struct PostTables {
  int channels = 4;                // entry floats: 2 (grey {L a, a}) or 4 (rgba), as the intermediate image
  std::vector<float> position;     // per class (transparent class last): value-axis position; -1: not a value
  std::vector<float> entry;        // (count + 1) entries of `channels` floats, premultiplied and corrected; the
                                   // last repeats the one before, so entry i + 1 exists for every p
  int count = 1;                   // entries over positions [0, value classes - 1], evenly spaced
  float scale = 1;                 // entry index per unit of position
  const float* shade = nullptr;    // FrameTables::shade (per normal: diffuse factor, specular term), or null
  // Direct lighting (with the gradients' magnitudes): the sample's interpolated gradient g lit by the model
  // of build_frame_tables itself instead of the table's codes, in float,
  //     diffuse = k_a + sum k_d I |g.L| / |g|,  specular = sum k_s I (|g.H| / |g|)^power,
  // with L and H turned into the gradients' (physical) space by the view's rotation (unlit when g = 0).
  // Set by build_post_tables when the frame was lit (FrameTables::lit) with a whole exponent of at most
  // 1024 and an orthonormal rotation; otherwise (direct false) the table's codes, bilinearly.
  struct Light {
    float l[3], h[3];  // unit directions in physical space
    float kd, ks;      // k_d I, k_s I
  };
  bool direct = false;
  float ambient = 0;
  unsigned power = 0;
  std::vector<Light> lights;
  // Tests only: every pixel by the one-pixel loop, also where (colour, gradients' magnitudes, an AVX2 build)
  // the loop otherwise takes 8 neighbouring pixels a step (the same steps per pixel, in 8 lanes).
  bool one_pixel = false;
};

// From the classification and the view's FrameTables (which must outlive the result: shade is borrowed).
// Classes at or below min_opacity are transparent.
void build_post_tables(const ClassificationTable& table, const FrameTables& frame, float min_opacity, int channels,
                       PostTables* out);

// The unit direction of each normal code (decode_normal, as floats, 3 a code; kNoNormal: 0, 0, 0).
const float* normal_directions();

// encode_normal of (x, y, z) in float: the same cells (octahedral, kNormalBits a coordinate, rounded to
// the nearest), kNoNormal for the zero vector. The per-sample quantisation of composite_slices_post.
inline uint16_t encode_normal_fast(float x, float y, float z) {
  const float l1 = std::fabs(x) + std::fabs(y) + std::fabs(z);
  if (!(l1 > 0.0f) || !(l1 < 3e38f)) return kNoNormal;
  float px = x / l1, py = y / l1;
  if (z < 0.0f) {
    const float ox = (1.0f - std::fabs(py)) * (px >= 0.0f ? 1.0f : -1.0f);
    const float oy = (1.0f - std::fabs(px)) * (py >= 0.0f ? 1.0f : -1.0f);
    px = ox, py = oy;
  }
  constexpr float half_cells = 0.5f * float((1 << kNormalBits) - 1);
  const int ix = std::clamp(int((px + 1.0f) * half_cells + 0.5f), 0, (1 << kNormalBits) - 1);
  const int iy = std::clamp(int((py + 1.0f) * half_cells + 0.5f), 0, (1 << kNormalBits) - 1);
  return static_cast<uint16_t>((iy << kNormalBits) | ix);
}

// The gradient magnitude of each record of rle.voxels (rle.voxels.size() floats, in record order),
// taken from `per_voxel` (the volume's, x fastest: gradient_magnitudes, or interpolated_gradient_magnitudes
// for an interpolated-slice volume; the encoding's full ni, nj, nk are the volume's dims).
template <class Voxel>
std::vector<float> encoding_magnitudes(const RleVolume<Voxel>& rle, const std::vector<float>& per_voxel);

// A class's position on the value axis (PostTables::position): the class table's placed value, or the class
// index; -1 for the transparent class (a gap inside a run: not a value).
float post_position(const ClassificationTable& table, int cls);

// A gradient component as composite_slices_post holds it: rounded to half precision (11 significant bits,
// relative error at most 2^-11; the lighting's directions move by about 5e-4). Half the bytes of a float
// for the records the 8-pixel rows read, whose loads are a frame's cache misses; the fetched slots round
// alike, so every path composites the same sample.
inline float gradient_precision(float x) { return static_cast<float>(static_cast<_Float16>(x)); }

// PostRecords Definition: a shaded post-classified encoding's records as composite_slices_post's 8-pixel
// rows read them straight from the runs: per record its value-axis position (post_position; a gap record's
// is the loop's "missing" mark) and its gradient m n (the direction of its normal code times its magnitude,
// encoding_magnitudes, in half precision), one plane per lane, so that the same lane of 8 neighbouring
// records is one load. What the line fetches computed per slot and per frame is then computed once per
// encoding (the positions depend on the transfer function only, as the encoding does): 10 bytes a record.
struct PostRecords {
  static constexpr size_t kPad = 16;  // entries before and after each plane: a block reading past a run's
                                      // first or last record (with weight 0, or masked) stays inside
  size_t count = 0;                   // records
  std::vector<float> position;        // count + 2 kPad
  std::vector<_Float16> gradient;     // 3 planes (x, y, z) of count + 2 kPad
  const float* positions() const { return position.data() + kPad; }
  const _Float16* gradients(int c) const { return gradient.data() + size_t(c) * (count + 2 * kPad) + kPad; }
  size_t bytes() const { return position.size() * sizeof(float) + gradient.size() * sizeof(_Float16); }
};
// magnitudes: encoding_magnitudes of rle (one per record); unshaded records, or null: positions only (grey, unlit).
template <class Voxel>
PostRecords post_records(const RleVolume<Voxel>& rle, const ClassificationTable& table, const float* magnitudes);
extern template PostRecords post_records(const RleVolume<VoxelUnshaded>&, const ClassificationTable&, const float*);
extern template PostRecords post_records(const RleVolume<VoxelShaded>&, const ClassificationTable&, const float*);

// Composites slices [k_begin, k_end) of an encoding made with post_visibility into `image` (2 or 4
// channels, as tables.channels), front to back, post-classified; arguments as composite_slices (also
// stats->written: grown to hold every pixel written, as the spans the fetched lines reach in each row composited).
// magnitudes (shaded records with shading tables only; null: not used): encoding_magnitudes of rle.
// The taps' gradients are then interpolated as vectors, m_t n_t (n_t the direction of the tap's normal
// code, m_t its gradient's magnitude), and the sample is lit by the code of their sum,
//     (d, s) = shade(encode_normal_fast(sum w_t m_t n_t))    (unlit, d = 1 and s = 0, when the sum is 0),
// as the reference interpolates unnormalised gradients and normalises after: a tap on the surface
// (large gradient) sets the sample's normal, a tap in the flat inside or outside hardly does.
// (Weighting the shading terms by m_t instead, sum w m shade / sum w m, measured cthead 4.14-4.15
// against 4.21 without magnitudes; the vector sum is what the reference does.)
// records (null: not used): post_records of rle. For colour lit with the gradients' magnitudes, and for grey
// unshaded records, in an AVX2 build (not PostTables::one_pixel), the rows then read 8-pixel blocks' taps straight
// from the records under the runs of the row's two lines, with no line fetched into slots: the same sums in the
// same order (tests: colour bitwise the 8-pixel slot loop's pixels, grey the one-pixel loop's), at about half the
// frame time on cthead (docs/quality.md).
template <class Voxel>
void composite_slices_post(const RleVolume<Voxel>& rle, const ViewFactorization& f, const PostTables& tables,
                           float ert_threshold, int k_begin, int k_end, IntermediateImage& image,
                           CompositeStats* stats, const float* magnitudes = nullptr,
                           const PostRecords* records = nullptr);

extern template void composite_slices_post(const RleVolume<VoxelUnshaded>&, const ViewFactorization&,
                                           const PostTables&, float, int, int, IntermediateImage&, CompositeStats*,
                                           const float*, const PostRecords*);
extern template void composite_slices_post(const RleVolume<VoxelShaded>&, const ViewFactorization&,
                                           const PostTables&, float, int, int, IntermediateImage&, CompositeStats*,
                                           const float*, const PostRecords*);
extern template std::vector<float> encoding_magnitudes(const RleVolume<VoxelUnshaded>&, const std::vector<float>&);
extern template std::vector<float> encoding_magnitudes(const RleVolume<VoxelShaded>&, const std::vector<float>&);

}  // namespace sw
