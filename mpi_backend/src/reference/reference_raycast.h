// reference_raycast.h: a slow, high-quality ray caster that the shear-warp images are measured against.
//
// For every final pixel centre (c + 0.5, r + 0.5) it casts the ray of the
// same parallel camera as image_from_voxel (docs/conventions.md) through the
// volume and integrates front to back:
//   - the volume is the box [-0.5, n - 0.5] along each voxel axis (the
//     physical extent dims * spacing; each voxel a cell around its centre,
//     as the shear-warp slices are); the ray's part inside it is cut into
//     equal steps of at most `step` smallest spacings and sampled at each
//     step's midpoint, so a constant volume integrates exactly;
//   - post-classification: the scalar field is interpolated trilinearly
//     (clamped to the border voxels) and only then classified with the
//     transfer function itself (piecewise linear, evaluated at the continuous
//     value; no class table, no 8-bit anything);
//   - opacity per reference length (the smallest spacing) is corrected for
//     the step, 1 - (1 - a)^(h / s_min), in double;
//   - shading (when on) is the same two-sided Blinn-Phong as
//     build_frame_tables, evaluated at the exact normal: the trilinear
//     interpolation of the per-voxel central-difference gradient (physical
//     units, one-sided at the borders, as compute_normals), not quantised;
//     a zero gradient gets the unshaded colour;
//   - premultiplied colour rgb * a_h * diffuse + a_h * specular, composited
//     front to back in double, no early ray termination and no opacity
//     threshold. A ray stops only when its transmittance is exactly 0
//     (an opacity-1 sample), which changes nothing.
// Space known to be empty is skipped exactly: a sample in an 8^3-cell brick
// whose value range the transfer function maps to opacity 0 interpolates to
// opacity 0, so it is not evaluated.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

#include "render/image.h"
#include "transfer/transfer_function.h"
#include "render/volume.h"
#include "view/view.h"

namespace sw {

struct ReferenceOptions {
  double step = 0.25;            // largest sample step, in smallest spacings (> 0)
  int threads = 0;               // worker threads over image rows; 0 = hardware concurrency
  std::optional<bool> shading;   // override the transfer function's shading switch
};

struct ReferenceStats {
  double ms = 0;                 // wall time of the render
  uint64_t rays = 0;             // rays that hit the volume box
  uint64_t steps = 0;            // ray steps inside the box
  uint64_t samples = 0;          // steps actually classified (not in an empty brick)
};

// ReferenceRaycaster Definition: keeps the per-volume precomputation
// (gradients, brick value ranges) across views of one transfer function.
class ReferenceRaycaster {
 public:
  ReferenceRaycaster(std::shared_ptr<const Volume> volume, const TransferFunction& tf);

  // Renders one view: float RGBA, premultiplied, like Renderer::render.
  // Throws std::invalid_argument for an invalid view or step.
  Image render(const View& view, const ReferenceOptions& options, ReferenceStats* stats = nullptr);

 private:
  void ensure_gradients();

  std::shared_ptr<const Volume> volume_;
  TransferFunction tf_;
  std::vector<float> gradient_;        // 3 floats per voxel, x fastest; built on the first shaded render
  std::array<int, 3> bricks_{0, 0, 0}; // brick counts per axis
  std::vector<uint8_t> brick_empty_;   // 1 = every value in the brick's cells has opacity 0
};

// One-shot convenience form.
Image reference_raycast(const Volume& volume, const TransferFunction& tf, const View& view,
                        const ReferenceOptions& options = {}, ReferenceStats* stats = nullptr);

}  // namespace sw
