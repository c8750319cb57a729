// blend.h: blend modes: how the samples along a ray become a pixel.
//
//   composite  front-to-back `over` of classified samples (render/slice_compositing.h); the default
//   mip        maximum intensity projection: the largest resampled scalar along the ray, then classified
//   minip      minimum intensity projection: the smallest, then classified
//   average    the mean resampled scalar along the ray, then classified
//
// The projection modes follow ParaView and vtk.js: the scalar (here the value
// class; for average its position on a linear value axis) is projected, and the transfer function's
// colour and opacity are applied to the projected value (no opacity correction:
// the result is one sample, not a path). The shear-warp loop resamples slice k
// into the intermediate image exactly as for `composite` and keeps, per pixel,
// two floats (slice_compositing.cpp, channels 2):
//   mip     {s, s} with s = max over samples of bilinear(cls + 1)
//   minip   {s, s} with s = max over samples of bilinear(count - cls)   (min(v) = count - max(count - v))
//   average {S, W} with S = sum of bilinear(axis(cls)), W = sum of bilinear weights of taps inside the volume
// (cls the value class, count the value classes, axis() the value axis: the class
// index itself for uniform classes, the class's value rescaled for placed ones).
// A voxel the encoding leaves out, and a tap outside the volume, reads as zero, so
// zero is "no sample", the identity of both merges: partial images of several
// ranks combine by max (exact) or by sum (exact up to float regrouping), and a
// zero pixel may be cropped from a message. classify_projection then turns a
// projected image into premultiplied colours, which warp as `composite`'s do.
//
// What each mode still skips (the encoding's runs, blend_visibility()):
//   mip     voxels below t, the first class the TF maps above min_opacity, unless a voxel
//           of their 3x3 in-slice neighbourhood (a bilinear footprint) reaches t: a sample
//           all of whose taps are below t is below t, classifies as transparent, and is
//           never the projected maximum of a visible pixel; a sample with one tap at t or
//           above has all four taps kept, so it is exact. Pixels whose maximum reached the
//           largest class are skipped (nothing can raise them: blend_ert()).
//   minip   the same mirrored: voxels above the last visible class.
//   average nothing: every voxel inside the volume counts; no pixel saturates.
// The run-length encoding of `composite` (transparent runs by classified opacity)
// differs from these, so each mode has its own encoding.
#pragma once

#include <string>
#include <vector>

#include "render/classification.h"
#include "render/intermediate_image.h"

namespace sw {

enum class BlendMode { composite, mip, minip, average };

// The blend mode registry: the wire names, in enum order (the one C++ list of them).
const std::vector<std::string>& blend_mode_names();
const char* blend_mode_name(BlendMode m);
// Throws std::invalid_argument naming the valid modes.
BlendMode blend_mode_from_name(const std::string& name);
inline bool is_projection(BlendMode m) { return m != BlendMode::composite; }

// Which voxels an encoding for mode m keeps (rle.h EncodeInput): a voxel is
// visible when alpha[class] > min_opacity, and with keep_footprint also when a
// voxel of its 3x3 in-slice neighbourhood is.
struct VoxelVisibility {
  std::vector<float> alpha;        // per class: > min_opacity means visible
  float min_opacity = 0;           // threshold on alpha
  bool keep_footprint = false;     // keep the bilinear footprint of visible voxels too
};
VoxelVisibility blend_visibility(BlendMode m, const std::vector<float>& alpha, float min_opacity);
// The same over a table's classes: composite by each class's opacity, a projection by its value
// class's (ClassificationTable::value_alpha: gradient bins do not order the values, and projections
// ignore gradient opacity).
VoxelVisibility blend_visibility(BlendMode m, const ClassificationTable& t, float min_opacity);

// Per-view fetch tables of a projection mode: FrameTables::grey holds each
// class's two floats (see above; `cls` is the class's value class, and average's
// sum takes its position on the value axis, ClassificationTable::value_axis), and
// the transparent class zero.
void build_projection_tables(BlendMode m, const ClassificationTable& t, FrameTables* out);

// The compositor's saturation threshold on the second float: `requested` (the
// request's early termination) for composite; for mip and minip the largest
// value a sample can take (a pixel there cannot change); none for average.
float blend_ert(BlendMode m, float requested, int class_count);

// Projection Definition: what turns a projected image into colours.
struct Projection {
  BlendMode mode = BlendMode::composite;   // composite: nothing to do
  const ClassificationTable* table = nullptr;  // classes -> opacity, colour
  float min_opacity = 0;                   // classes at or below this opacity are transparent
};

// Classifies every pixel of `projected` (2 floats per pixel, as above) into `out`
// (same window; 2 channels for a grey table, else 4; premultiplied): the class
// coordinate x (mip: s - 1, minip: count - s, average: S / W, a position on the
// value axis taken back to the classes), clamped to the value classes, reads the
// value-class table linearly between floor(x) and floor(x) + 1, with the classes at
// or below min_opacity as zero; a pixel with no sample is zero.
void classify_projection(const Projection& p, const IntermediateImage& projected, IntermediateImage* out);

}  // namespace sw
