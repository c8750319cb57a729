// rle.h: run-length encoded classified volume for one principal axis (Lacroute & Levoy, sec. 4).
//
// The volume is stored as slices along k, each slice as voxel lines along i
// (one line per j). A line keeps only its runs of non-transparent voxels;
// transparent voxels cost nothing to store or to composite. The encoding can
// cover a sub-block of the volume (a rank's module): lines and runs carry
// global (i, j, k) coordinates, and voxels outside it read as transparent.
#pragma once

#include <cstdint>
#include <functional>
#include <variant>
#include <vector>

#include "render/classification.h"
#include "view/factorization.h"

namespace sw {

// Transparent gaps shorter than this inside a line are stored (as the
// transparent class, see FrameTables) instead of splitting the run.
constexpr int kRunGapMerge = 8;

// Stored per non-transparent voxel.
struct VoxelUnshaded {
  uint16_t cls;     // class index
};
struct VoxelShaded {
  uint16_t cls;     // class index
  uint16_t normal;  // quantised normal code (kNoNormal for zero gradient)
};

// Run Definition: voxels [begin, end) of a line are non-transparent.
struct Run {
  int32_t begin;    // first voxel index along i (global)
  int32_t end;      // one past the last
  uint32_t data;    // index of voxel `begin` in RleVolume::voxels
};

// Which voxels of line (j, k) an encoding keeps: [i_begin, i_end) along i.
// Returning an empty range drops the line. Used to encode a rank's module.
using LineRange = std::function<void(int j, int k, int* i_begin, int* i_end)>;

// RleVolume Definition
template <class VoxelT>
struct RleVolume {
  using Voxel = VoxelT;                    // record kind
  int axis_k = 2, axis_i = 0, axis_j = 1;  // object axes of k, i, j
  int ni = 0, nj = 0, nk = 0;              // full volume size along i, j, k
  int j_begin = 0, j_end = 0;              // lines stored: j in [j_begin, j_end)
  int k_begin = 0, k_end = 0;              // slices stored: k in [k_begin, k_end)
  std::vector<uint32_t> line_runs;         // per stored line: first run; size lines+1
  std::vector<Run> runs;                   // all runs, line by line
  std::vector<Voxel> voxels;               // non-transparent voxels, run by run
  uint64_t stored_voxels = 0;              // voxels inside the stored range (transparent or not)
  uint32_t max_line_runs = 0;              // most runs in one line (sizes the compositor's scratch)

  bool has_line(int j, int k) const { return j >= j_begin && j < j_end && k >= k_begin && k < k_end; }
  size_t line_index(int j, int k) const { return size_t(k - k_begin) * (j_end - j_begin) + (j - j_begin); }
  size_t bytes() const {
    return line_runs.size() * sizeof(uint32_t) + runs.size() * sizeof(Run) + voxels.size() * sizeof(Voxel);
  }
};

// An encoding of either record kind (none yet: monostate).
using AnyRle = std::variant<std::monostate, RleVolume<VoxelUnshaded>, RleVolume<VoxelShaded>>;

// Where the classified voxels of line (j, k) live when they are not one dense
// x-fastest array (a rank's module storage): class of voxel i is cls[i * stride],
// its normal nrm[i * stride] (nrm may be null), valid for i in [i_begin, i_end).
struct LineData {
  const uint16_t* cls = nullptr;           // class of voxel i = 0 (virtual origin; only [i_begin, i_end) is read)
  const uint16_t* nrm = nullptr;           // normal code of voxel i = 0, or null
  ptrdiff_t stride = 1;                    // elements between voxels i and i+1
  int i_begin = 0, i_end = 0;              // stored voxels of the line
  // Optional min-max summary (Lacroute's min-max octree, one level): for each
  // kSegment voxels from i = 0, the smallest class | the largest << 16. A segment
  // whose class range holds no visible class is skipped without reading it.
  const uint32_t* segments = nullptr;
};
constexpr int kSegmentShift = 5;           // segments of 32 voxels
constexpr int kSegment = 1 << kSegmentShift;
using LineSource = std::function<LineData(int j, int k)>;

// Input of an encoding: per-voxel class indices (x fastest), optional
// normals (needed for VoxelShaded), the classification (a voxel is
// transparent when alpha[cls] <= min_opacity), and the axis permutation.
struct EncodeInput {
  const uint16_t* classes = nullptr;       // class index per voxel, x fastest
  const uint16_t* normals = nullptr;       // normal code per voxel, or null
  std::array<int, 3> dims{0, 0, 0};        // volume dims x, y, z
  const std::vector<float>* alpha = nullptr;  // class -> opacity
  float min_opacity = 0;                   // opacity at or below this is transparent
  int axis_k = 2;                          // principal axis
  int j_begin = 0, j_end = -1;             // line range to encode (-1: all)
  int k_begin = 0, k_end = -1;             // slice range to encode (-1: all)
  LineRange line_range;                    // optional per-line i range
  const VoxelRegion* region = nullptr;     // optional crop box and clip planes: voxels outside are left out
  LineSource line_source;                  // optional: voxels come from here instead of classes/normals
  bool keep_footprint = false;             // also keep a transparent voxel when one of its 3x3 in-slice
                                           // neighbours (a bilinear footprint) is visible (blend.h: mip, minip)
};

// Lines the caller knows to be encoded already, identically, in a previous
// encoding (same voxels, classification and i range): they are copied from
// it instead of read and encoded again. A line's runs depend only on its own
// voxels and range, so a copy equals a fresh encoding.
template <class Voxel>
struct ReuseLines {
  const RleVolume<Voxel>* previous = nullptr;  // the earlier encoding
  std::function<bool(int j, int k)> same;      // line (j, k) is encoded there identically
};

template <class Voxel>
RleVolume<Voxel> encode_rle(const EncodeInput& in, const ReuseLines<Voxel>& reuse = {});

// RleSlices Definition: a read-only view of an encoding's slices, over an
// RleVolume or over bytes received from another rank (no copy either way).
template <class Voxel>
struct RleSlices {
  int axis_k = 2, ni = 0, nj = 0, nk = 0;  // as RleVolume
  int j_begin = 0, j_end = 0;              // lines
  int k_begin = 0, k_end = 0;              // slices
  uint64_t stored_voxels = 0;              // as RleVolume
  uint32_t max_line_runs = 0;              // as RleVolume
  const uint32_t* line_runs = nullptr;     // n_lines + 1 entries
  size_t n_lines = 0;
  const Run* runs = nullptr;               // n_runs entries
  size_t n_runs = 0;
  const Voxel* voxels = nullptr;           // n_voxels entries
  size_t n_voxels = 0;
};
template <class Voxel>
RleSlices<Voxel> slices_of(const RleVolume<Voxel>& r) {
  return {r.axis_k, r.ni, r.nj, r.nk, r.j_begin, r.j_end, r.k_begin, r.k_end, r.stored_voxels, r.max_line_runs,
          r.line_runs.data(), r.line_runs.empty() ? 0 : r.line_runs.size() - 1, r.runs.data(), r.runs.size(),
          r.voxels.data(), r.voxels.size()};
}

// Appends `next`, an encoding of the slices that follow `into`'s (same axis,
// same lines), to `into` (empty: `into` becomes `next`): encoding a volume
// slab by slab and appending gives the encoding of the whole, so the work can
// be split between ranks.
template <class Voxel>
void append_slices(RleVolume<Voxel>& into, const RleSlices<Voxel>& next);
template <class Voxel>
void append_slices(RleVolume<Voxel>& into, const RleVolume<Voxel>& next) {
  append_slices(into, slices_of(next));
}

extern template RleVolume<VoxelUnshaded> encode_rle(const EncodeInput&, const ReuseLines<VoxelUnshaded>&);
extern template RleVolume<VoxelShaded> encode_rle(const EncodeInput&, const ReuseLines<VoxelShaded>&);
extern template void append_slices(RleVolume<VoxelUnshaded>&, const RleSlices<VoxelUnshaded>&);
extern template void append_slices(RleVolume<VoxelShaded>&, const RleSlices<VoxelShaded>&);

}  // namespace sw
