// classification.h: scalar (and gradient magnitude) -> class index, class -> opacity/colour,
// per-view correction and shading tables.
//
// Voxels are classified through a table instead of storing 8-bit opacities (as
// VolPack does), so opacity is never quantised to 8 bits:
//   - every voxel gets a class index. For integer data whose range spans at
//     most kMaxClasses values the table has one entry per integer value, so
//     classification is exact whatever the transfer function (and the classes
//     never change). Otherwise (wider integer ranges, float data) the classes
//     are placed for the transfer function (place_classes): one at every
//     breakpoint (and, for integer data, at the integers either side of it),
//     the others spread over the segments in proportion to how much opacity and
//     colour change along them, so a feature narrower than a uniform class
//     (an opacity spike on one value) is evaluated where the voxels carry it,
//     and a voxel takes the class nearest its value;
//   - with gradient opacity the class also says which gradient bin the voxel's
//     gradient magnitude falls in (bins placed the same way over the
//     gradient_opacity points): class = value class + value_count * bin;
//   - a ClassificationTable holds the transfer function at every class;
//   - per view, FrameTables hold the opacity corrected for the sample length d,
//         alpha_d = 1 - (1 - alpha)^d = -expm1(d * log1p(-alpha)),
//     (log1p/expm1 keep tiny alphas exact and alpha = 1 exactly 1), the
//     premultiplied colour, and, when shading, a shade table per quantised normal.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <vector>

#include "render/crop_clip.h"
#include "transfer/transfer_function.h"
#include "render/volume.h"

namespace sw {

constexpr int kMaxClasses = 4096;          // value classes at most (12 bits)
constexpr int kMaxGradientBins = 15;       // gradient bins at most: kMaxClasses * 15 classes and the transparent
                                           // one fit a uint16 index (kMaxGradientPoints, transfer_function.h, fit)
constexpr int kNormalBits = 7;             // octahedral normal: 7 bits per coordinate
constexpr int kNormalCount = 1 << (2 * kNormalBits);  // 16384 quantised directions
constexpr uint16_t kNoNormal = kNormalCount;          // zero gradient: lit as unshaded

// Quantisation Definition: scalar value (and gradient magnitude) -> class index
struct ClassQuantizer {
  double value_min = 0;                    // uniform classes: value of class 0
  double classes_per_value = 1;            // uniform classes: index = round((value - value_min) * classes_per_value)
  int value_count = 1;                     // value classes
  int count = 1;                           // classes in all: value_count * max(1, gradient bins)
  std::vector<double> values;              // placed classes: value of each class, ascending (empty: uniform)
  std::vector<double> gradients;           // gradient bins: normalized magnitude of each, ascending (empty: none)
  double gradient_max = 0;                 // physical gradient magnitude that normalizes to 1

  uint16_t index_of(float value) const;                   // value class (the class without gradient bins)
  uint16_t index_of(float value, double gradient) const;  // class; gradient in physical units
  double value_of(int index) const;        // value the class stands for
  double gradient_of(int index) const;     // normalized gradient magnitude the class stands for (0 without bins)
  bool has_gradient() const { return !gradients.empty(); }
  bool operator==(const ClassQuantizer& o) const;

  // Lookup acceleration for placed classes (built by make_quantizer): lut[cell] is
  // the first class at or above the cell's start, cell = (value - value_min) * lut_per_value.
  std::vector<uint16_t> lut;
  double lut_per_value = 0;
};

// Classes for the data alone: exact for integer data of at most kMaxClasses
// values, else kMaxClasses uniform ones (the transfer function's table is all that changes).
ClassQuantizer make_quantizer(const Volume& v);
// Classes for the data and the transfer function: the above when it is exact,
// else placed at the TF's breakpoints; gradient bins when the TF has gradient
// opacity (gradient_max: the data set's largest gradient magnitude).
ClassQuantizer make_quantizer(const Volume& v, const TransferFunction& tf, double gradient_max);

// Sorted points over [lo, hi] at most `budget` of them: every breakpoint (and,
// for integer data, the integers either side of it; for a step, the value just
// below it), then, one at a time, a point more in the segment whose table error
// variation / (points inside + 1) is largest (a segment of equal ends needs
// none: the function is constant along it). variation(a, b): how much the
// function changes from a to b. Integer data gets integer points only.
std::vector<double> place_classes(double lo, double hi, bool integer, std::vector<double> breakpoints,
                                  const std::vector<double>& steps, int budget,
                                  const std::function<double(double, double)>& variation);

// ClassificationTable Definition: the transfer function sampled at every class.
struct ClassificationTable {
  std::vector<float> alpha;                // opacity per reference length, [0, 1]
  std::vector<std::array<float, 3>> rgb;   // colour, [0, 1]
  bool grey = true;                        // every colour has r = g = b
  bool shaded = false;                     // gradient shading enabled
  Shading shading;                         // lighting parameters when shaded
  VoxelRegion region;                      // crop box and clip planes: voxels outside are left out of the
                                           // encodings whatever their class (crop_clip.h)
  // Projections (render/blend.h) classify a projected value, not a voxel: the TF per value class (class c
  // stands for value class c % value_count), without the gradient factor (projections ignore gradient
  // opacity, as they ignore shading), and where the classes are placed for the TF, each value class's
  // value on a linear axis (what `average` sums).
  int value_count = 0;                     // value classes (0: a table built by hand, every class one)
  std::vector<float> value_alpha;          // opacity per value class, no gradient factor
  std::vector<std::array<float, 3>> value_rgb;  // colour per value class
  std::vector<float> value_axis;           // placed classes: (value - first) / (last - first) * (value_count - 1),
                                           // ascending; empty for uniform classes (the axis is the class index)
};

ClassificationTable build_classification_table(const TransferFunction& tf, const Volume& v, const ClassQuantizer& q,
                                               bool shading_enabled);

// Class index of every voxel (x fastest), from the scalar values (and their
// gradient magnitudes when q has gradient bins).
std::vector<uint16_t> quantize_volume(const Volume& v, const ClassQuantizer& q);
// The same for slices z in [z_begin, z_end) of `slab`, which holds slices
// [slab_z0, slab_z0 + slab.dims[2]) of a volume nz deep, with one halo slice on each
// side where the volume has one (as compute_normals_slab).
std::vector<uint16_t> quantize_slab(const Volume& slab, int slab_z0, int nz, int z_begin, int z_end,
                                    const ClassQuantizer& q);
// Largest gradient magnitude (physical units) over slices [z_begin, z_end) of `slab` (as above).
double max_gradient_slab(const Volume& slab, int slab_z0, int nz, int z_begin, int z_end);

// Octahedral encoding of a unit direction into kNormalCount cells, and back.
uint16_t encode_normal(Vec3 n);
Vec3 decode_normal(uint16_t code);

// Quantised gradient direction of every voxel (x fastest): central
// differences (one-sided at the borders) in physical units, i.e. divided by
// the spacing, so anisotropic voxels get correct normals.
// d/dx of samples p[-stride], p[0], p[stride] at position pos of n, spacing h:
// central differences, one-sided at the borders (0 for a single sample). The
// one formula every gradient in the project uses, so normals computed from a
// rank's slab and from the whole volume are bit-identical.
inline double central_difference(const float* p, int pos, int n, size_t stride, double h) {
  if (n == 1) return 0.0;
  if (pos == 0) return (p[stride] - p[0]) / h;
  if (pos == n - 1) return (p[0] - p[-static_cast<ptrdiff_t>(stride)]) / h;
  return (p[stride] - p[-static_cast<ptrdiff_t>(stride)]) / (2 * h);
}

// Gradient of voxel (x, y, z) (global z) of a slab as above: central differences in
// physical units along x, y, z; positions are global, so a rank's slab (with one
// halo slice each side) gets exactly the gradient the whole volume would.
inline Vec3 gradient_at(const Volume& slab, int slab_z0, int nz, int x, int y, int z) {
  const float* p = &slab.data[slab.index(x, y, z - slab_z0)];
  const size_t sy = slab.dims[0], sz = size_t(slab.dims[0]) * slab.dims[1];
  return {central_difference(p, x, slab.dims[0], 1, slab.spacing.x),
          central_difference(p, y, slab.dims[1], sy, slab.spacing.y), central_difference(p, z, nz, sz, slab.spacing.z)};
}

std::vector<uint16_t> compute_normals(const Volume& v);
// The same for slices z in [z_begin, z_end) of a volume nz slices deep, from
// `slab`, which holds slices [slab_z0, slab_z0 + slab.dims[2]) including one
// halo slice on each side where the volume has one.
std::vector<uint16_t> compute_normals_slab(const Volume& slab, int slab_z0, int nz, int z_begin, int z_end);

// Length of every voxel's gradient (gradient_at, physical units; x fastest): what the normal codes
// of compute_normals drop (post-classification weights its taps' shading by it, post_classification.h).
std::vector<float> gradient_magnitudes(const Volume& v);

// Per-view tables. Entries are premultiplied and corrected for sample_length.
struct FrameTables {
  uint16_t transparent_class = 0;          // extra last class whose entries are all zero
  std::vector<float> grey;                 // per class: {L*alpha_d, alpha_d}
  std::vector<float> rgba;                 // per class: {r*alpha_d, g*alpha_d, b*alpha_d, alpha_d}
  std::vector<float> shade;                // per normal code (kNormalCount+1): {diffuse factor, specular term}
  // What `shade` was made from, when build_frame_tables lit it (shaded tables only; otherwise `lit` is false):
  // the rotation it turned the normals by, so a renderer that has a sample's own gradient
  // (composite_slices_post) can light it by the same model without the table.
  bool lit = false;
  Mat3 world_from_physical;
};

// Opacity corrected for a sample of length d (in reference lengths).
inline float corrected_alpha(double alpha, double d);

void build_frame_tables(const ClassificationTable& table, double sample_length, const Mat3& world_from_physical,
                        FrameTables* out);

inline float corrected_alpha(double alpha, double d) {
  if (!(alpha > 0)) return 0.0f;
  if (alpha >= 1) return 1.0f;
  return static_cast<float>(-std::expm1(d * std::log1p(-alpha)));
}

}  // namespace sw
