// view_work.h: one view's work per (slice, voxel line) as the renderer meets it, for the time-balanced cuts.
//
// The renderer's time is not its non-transparent voxels (docs/scaling.md): a
// line costs per run it holds, and a voxel costs only if its pixel is still
// open when its slice comes (early ray termination, the opaque-pixel skip).
// ViewWork holds, for one view's principal axis and offsets, per slice k and
// per voxel line along either cut axis (i for cut u, j for cut v):
//   composited  samples blended, estimated by a front-to-back opacity pass
//               (estimate_view_work) or counted by a renderer;
//   runs        runs of non-transparent voxels (the run-length encoding's runs
//               along i): starting on line i (cut u), or on scanline j (cut v);
//   crossing    (cut u) runs that cover line i and began before it: a strip of
//               columns from line i holds them too, cut at its edge (its own
//               encoding stores every run that meets its lines);
// and per slice k the scanlines [j_lo, j_hi) from its first to past its last
// scanline with a non-transparent voxel: the renderer walks a slice's rows only
// there (render/slice_compositing.cpp, nonempty_lines), each row at a cost.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "view/factorization.h"

namespace sw {

// ViewWork Definition: per-(slice, line) work tables of one view.
struct ViewWork {
  int axis_k = -1, ni = 0, nj = 0, nk = 0;  // the factorization it was made for (-1: none)
  std::vector<int64_t> composited_i;        // [k * ni + i]: samples composited on line i of slice k (summed over j)
  std::vector<int64_t> composited_j;        // [k * nj + j]: the same summed over i
  std::vector<int64_t> runs_i;              // [k * ni + i]: runs starting at i in slice k (over every scanline j)
  std::vector<int64_t> runs_j;              // [k * nj + j]: runs of scanline j of slice k
  std::vector<int64_t> crossing_i;          // [k * ni + i]: runs of slice k covering i that began before i (empty: not made)
  std::vector<int> j_lo, j_hi;              // [k]: slice k's scanlines with a run lie in [j_lo, j_hi) (equal: none; empty: not made)

  // Made for this factorization's principal axis and size (offsets may differ: a close view's tables serve).
  bool fits(const ViewFactorization& f) const {
    return axis_k == f.axis_k && ni == f.ni && nj == f.nj && nk == f.nk;
  }
};

// The tables of view f by one front-to-back pass over the classified volume
// that follows the renderer's alpha channel: pixel (u, v) of slice k samples
// the bilinear blend of its four voxels' opacities (corrected for
// f.sample_length, 0 at or below min_opacity); a sample > 0 at a pixel whose
// alpha is below ert_threshold is composited, alpha <- alpha + (1 - alpha) s,
// and counted on the line that owns its pixel, u - io(k) (v - jo(k)), clamped
// to the slice. Runs are counted on the voxels. Costs about four operations per
// voxel of the volume (a serial render's order of work, without colours).
// classes: one class per voxel of a dims volume, x fastest; alpha: per class.
ViewWork estimate_view_work(const uint16_t* classes, std::array<int, 3> dims, const std::vector<float>& alpha,
                            const ViewFactorization& f, float ert_threshold, float min_opacity);

}  // namespace sw
