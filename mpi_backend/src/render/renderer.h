// renderer.h: the serial shear-warp renderer (classify -> encode -> composite -> warp).
//
// A Renderer keeps one volume resident. Changing the transfer function
// re-classifies; the run-length encoding for a principal axis is built the
// first time a view needs that axis and cached; a view change alone costs only
// composite + warp.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <optional>

#include "render/blend.h"
#include "render/crop_clip.h"
#include "render/image.h"
#include "render/leave_out.h"
#include "render/post_classification.h"
#include "transfer/transfer_function.h"
#include "render/volume.h"
#include "view/factorization.h"
#include "view/view.h"

namespace sw {

struct RenderOptions {
  float ert_threshold = 1.0f;            // early ray termination: stop a pixel at alpha >= this; 1 = exact
  float min_opacity = 0.0f;              // voxels below this (uncorrected) opacity count as transparent; 0 = exact
  std::optional<bool> shading;           // override the transfer function's shading switch
  std::optional<Vec3> background;        // composite over this colour (opaque result); none = transparent
  BlendMode blend = BlendMode::composite; // how samples along a ray combine (blend.h); projections are unshaded
  CropBox crop;                          // voxels kept, in normalized data coordinates (crop_clip.h)
  std::vector<ClipPlane> clip_planes;    // half-spaces removed (crop_clip.h)
  LeaveOut leave_out;                    // benchmark and tests only: turn an exact skip off (leave_out.h)
  int slice_samples = 1;                 // samples per voxel slice along the coarsest axis, 1..kMaxSliceSamples
                                         // (interpolated_slices.h); 1 = the voxel slices only
  Classification classification = Classification::pre;  // post: classify each resampled sample
                                         // (post_classification.h; composite without gradient opacity only)
};

// Per-stage wall times in milliseconds and work counters of one render.
struct RenderStats {
  double classify_ms = 0;                // transfer function -> per-voxel class (0 when cached)
  double encode_ms = 0;                  // run-length encoding for this principal axis (0 when cached)
  double composite_ms = 0;               // slices -> intermediate image
  double warp_ms = 0;                    // intermediate -> final image
  uint64_t voxels_composited = 0;        // non-transparent voxel samples blended into the intermediate image
  uint64_t pixels_skipped_opaque = 0;    // intermediate pixel visits skipped as already opaque
  int principal_axis = 2;                // k axis of this view (0=x, 1=y, 2=z)
  int inter_width = 0, inter_height = 0; // intermediate image size
  int channels = 0;                      // floats per intermediate pixel: 2 (grey table, projections) or 4
  uint64_t rle_voxels = 0;               // voxel records in this axis's encoding (what compositing may visit)
  size_t rle_bytes = 0;                  // size of that encoding
};

class RendererImpl;

// Renderer Definition
class Renderer {
 public:
  explicit Renderer(std::shared_ptr<const Volume> volume);
  ~Renderer();
  Renderer(Renderer&&) noexcept;
  Renderer& operator=(Renderer&&) noexcept;

  // Sets the classification; the next render re-classifies (only if it changed).
  void set_transfer_function(const TransferFunction& tf);
  const TransferFunction& transfer_function() const;

  // Renders one view; stats (if given) receives the stage times and counters.
  Image render(const View& view, const RenderOptions& options, RenderStats* stats = nullptr);

  const Volume& volume() const;

 private:
  std::unique_ptr<RendererImpl> impl_;
};

}  // namespace sw
