// classification.h: scalar -> class index, class -> opacity/colour, per-view correction and shading tables.
//
// Voxels are classified through a table instead of storing 8-bit opacities (as
// VolPack does), so opacity is never quantised to 8 bits:
//   - every voxel gets a class index, a quantisation of its scalar value. For
//     integer data whose range spans at most kMaxClasses values the table has
//     one entry per integer value, so classification is exact;
//   - a ClassificationTable holds the transfer function at every class;
//   - per view, FrameTables hold the opacity corrected for the sample length d,
//         alpha_d = 1 - (1 - alpha)^d = -expm1(d * log1p(-alpha)),
//     (log1p/expm1 keep tiny alphas exact and alpha = 1 exactly 1), the
//     premultiplied colour, and, when shading, a shade table per quantised normal.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "render/transfer_function.h"
#include "render/volume.h"

namespace sw {

constexpr int kMaxClasses = 4096;          // class table entries at most (12 bits); one more is the transparent class
constexpr int kNormalBits = 7;             // octahedral normal: 7 bits per coordinate
constexpr int kNormalCount = 1 << (2 * kNormalBits);  // 16384 quantised directions
constexpr uint16_t kNoNormal = kNormalCount;          // zero gradient: lit as unshaded

// Quantisation Definition: scalar value -> class index
struct ClassQuantizer {
  double value_min = 0;                    // value of class 0
  double classes_per_value = 1;            // index = round((value - value_min) * classes_per_value)
  int count = 1;                           // number of classes

  uint16_t index_of(float value) const;
  double value_of(int index) const { return value_min + (classes_per_value > 0 ? index / classes_per_value : 0.0); }
};

ClassQuantizer make_quantizer(const Volume& v);

// ClassificationTable Definition: the transfer function sampled at every class.
struct ClassificationTable {
  std::vector<float> alpha;                // opacity per reference length, [0, 1]
  std::vector<std::array<float, 3>> rgb;   // colour, [0, 1]
  bool grey = true;                        // every colour has r = g = b
  bool shaded = false;                     // gradient shading enabled
  Shading shading;                         // lighting parameters when shaded
};

ClassificationTable build_classification_table(const TransferFunction& tf, const Volume& v, const ClassQuantizer& q,
                                               bool shading_enabled);

// Class index of every voxel (x fastest), from the scalar values.
std::vector<uint16_t> quantize_volume(const Volume& v, const ClassQuantizer& q);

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

std::vector<uint16_t> compute_normals(const Volume& v);
// The same for slices z in [z_begin, z_end) of a volume nz slices deep, from
// `slab`, which holds slices [slab_z0, slab_z0 + slab.dims[2]) including one
// halo slice on each side where the volume has one.
std::vector<uint16_t> compute_normals_slab(const Volume& slab, int slab_z0, int nz, int z_begin, int z_end);

// Per-view tables. Entries are premultiplied and corrected for sample_length.
struct FrameTables {
  uint16_t transparent_class = 0;          // extra last class whose entries are all zero
  std::vector<float> grey;                 // per class: {L*alpha_d, alpha_d}
  std::vector<float> rgba;                 // per class: {r*alpha_d, g*alpha_d, b*alpha_d, alpha_d}
  std::vector<float> shade;                // per normal code (kNormalCount+1): {diffuse factor, specular term}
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
