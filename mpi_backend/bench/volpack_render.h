// volpack_render.h: Lacroute's VolPack driven with our volume, transfer function and camera.
//
// VolpackRenderer is the reference side of bench_volpack: it hands VolPack the
// same data set, transfer function, image size, early-termination threshold
// and minimum voxel opacity as sw::Renderer gets, and builds VolPack's view so
// that its image lands on ours pixel for pixel (same orientation, scale and
// centre; see docs/benchmarks.md "Matching VolPack's camera").
//
// What VolPack gets, and where it cannot match us exactly:
//   - scalars: 8 bits, index = round((v - vmin) * 255 / (vmax - vmin)) over the
//     volume's value_range (identity for u8 data spanning 0..255); we classify
//     integer data exactly (up to 4096 classes);
//   - opacity: the TF's opacity at idx/255, per reference length (the smallest
//     spacing); VolPack stores it in 8 bits and corrects it per view with
//     1 - (1 - a)^sqrt(1 + si^2 + sj^2), counting slice steps, where we use the
//     physical sample length. For isotropic voxels that is the same thing and
//     one context holds VolPack's usual three classified copies. For
//     anisotropic voxels there is one context per principal axis k, holding
//     only that axis' copy, classified with a_k = 1 - (1 - a)^(s_k / s_min)
//     (and the min voxel opacity mapped the same way), and VP_AXIS_OVERRIDE
//     makes VolPack composite along our principal axis. Per slice step VolPack
//     then has optical depth s_k sqrt(1 + si^2 + sj^2) where ours has
//     sqrt(s_k^2 + (si s_i)^2 + (sj s_j)^2) (in units of s_min): equal for
//     views along k, 0.63x..1.41x ours at worst for 1:1:2 voxels;
//   - colour: the TF's colour at idx/255; unshaded, one material whose colour
//     table is indexed by the scalar; shaded, one material per colour channel
//     (ambient + diffuse, weighted by the TF colour) plus one white specular
//     material, so colour = tf_rgb * (k_a + k_d |N.L|) + k_s |N.H|^n as ours;
//   - normals: our gradient (central differences over the float data divided by
//     the spacing, one-sided at borders) encoded with vpNormalIndex (13 bits);
//     a zero gradient gets the unshaded colour, as ours;
//   - lights: our eye-space directions (towards the light), two-sided lighting
//     (VP_LIGHT_BOTH_SIDES gives |N.L| and |N.H|, as ours).
#pragma once

#include <array>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "render/image.h"
#include "transfer/transfer_function.h"
#include "render/volume.h"
#include "view/view.h"

struct _vp_context;  // vpContext (volpack.h), kept out of this header

namespace swbench {

// Thrown when the min voxel opacity leaves no voxel to render (VolPack
// cannot render an empty classified volume).
struct EmptyClassification : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Quantisation of a volume's scalars to VolPack's 8 bits (the classification
// table's index for 8-bit tables).
std::vector<uint8_t> quantize_to_u8(const sw::Volume& v);

// Work done once per (volume, transfer function, min opacity).
struct VolpackSetupStats {
  double quantize_ms = 0;                   // float -> 8-bit scalars (+ normals when shaded)
  double classify_ms = 0;                   // vpClassifyVolume: 3 run-length encoded copies
  std::array<long, 3> rle_bytes{0, 0, 0};   // VP_VIEW_X/Y/Z_SIZE: bytes of each classified copy
  bool per_axis_contexts = false;           // anisotropic voxels: one context per principal axis
  int color_channels = 1;                   // 1 (grey) or 3 (RGB)
  int materials = 1;                        // VolPack materials in the lookup shader
  bool shaded = false;                      // normal-based shading on
};

// VolpackRenderer Definition
class VolpackRenderer {
 public:
  // Classifies `volume` with `tf` (VolPack keeps only the classified copies).
  // min_voxel_opacity: VP_MIN_VOXEL_OPACITY, voxels at or below it are dropped.
  VolpackRenderer(const sw::Volume& volume, const sw::TransferFunction& tf, double min_voxel_opacity);
  ~VolpackRenderer();
  VolpackRenderer(const VolpackRenderer&) = delete;
  VolpackRenderer& operator=(const VolpackRenderer&) = delete;

  // Frame Stages (the bench times shade() and render() separately)
  // Loads the view matrices, the image buffer and VP_MAX_RAY_OPACITY.
  void set_view(const sw::View& view, double max_ray_opacity);
  // vpShadeTable for the current view (lighting turns with the camera); a no-op unshaded.
  void shade();
  // vpRenderClassifiedVolume into the image buffer.
  void render();

  // All three stages; the result as our Image.
  sw::Image render(const sw::View& view, double max_ray_opacity);

  // Last rendered image: premultiplied float RGBA, row 0 at the top.
  sw::Image image() const;
  // Last rendered image: VolPack's own bytes, 8-bit premultiplied, grey
  // replicated, as RGB (row 0 at the top).
  std::vector<uint8_t> rgb8() const;

  const VolpackSetupStats& setup_stats() const { return setup_; }
  int principal_axis() const;               // VP_VIEW_AXIS of the current view

 private:
  // Everything the constructor does after checking the dims.
  void classify(const sw::Volume& volume, const sw::TransferFunction& tf, double min_voxel_opacity);
  // Lookup shader, materials and lights of one context.
  void set_up_shader(_vp_context* vpc, const sw::TransferFunction& tf);

  std::array<_vp_context*, 3> contexts_{};  // [0] all axes, or [k] principal axis k only (per_axis_contexts)
  _vp_context* active_ = nullptr;           // context of the current view
  std::array<int, 3> dims_{0, 0, 0};        // voxels along x, y, z
  sw::Vec3 spacing_{1, 1, 1};               // physical voxel size
  std::array<std::vector<float>, 3> classify_tables_;  // opacity per 8-bit scalar, per context (VolPack keeps the pointer)
  std::vector<float> color_table_;          // shade table [color index][material][channel], 0..255, shared
  std::vector<float> weight_table_;         // material weights [scalar][material], shared
  std::vector<uint8_t> pixels_;             // VolPack's image: W*H*(2 or 4) bytes
  int width_ = 0, height_ = 0;              // current image size
  VolpackSetupStats setup_;                 // classification stats
};

}  // namespace swbench
