// module_render.h: one rank's share of a view: encode its module's voxels, composite its slices.
//
// A rank renders the Module the partition gave it (partition/partition.h):
//   - encode: the run-length encoding keeps only the module's slices and, in
//     each, its `needed` voxel lines (halo included); lines along the cut
//     axis are i (cut u) or j (cut v);
//   - composite: the module's slices, front to back, into an IntermediateImage
//     whose window is the module's region (region_u x region_v); an empty
//     module gets an empty window and does no work.
// Sample ownership follows the partition:
//   - strip and slab modules (slice, sheared, 1d, 2d, balanced): every pixel of
//     the window takes every slice of the module; the halo makes the window's
//     pixels bit-identical to the serial renderer's;
//   - volume blocks (Compositing::over): each (pixel, slice) sample belongs to
//     the one block whose owned lines hold its lower tap l = u - io(k) - 1 along
//     the cut axis (the first block also takes l = -1), so the blocks' partial
//     images can be combined with `over` without counting a sample twice. The
//     halo line makes the block also touch the one pixel column (row) on each
//     side whose sample is another block's: slice by slice, those pixels are
//     saved, the slice is composited by the serial loop, and they are put back
//     (with the opaque-pixel links of their rows rebuilt if one had turned
//     opaque), so the owned samples are blended exactly as the serial renderer
//     blends them, at the cost of two pixel columns per slice.
//
// The encoding is cached in the ModuleRenderer: a frame whose module needs no
// line beyond the cached ones (same partition, or a view change that stays
// inside the cached lines) does not re-encode. halo_margin widens the encoded
// lines so that small view changes keep hitting the cache. When some slice's
// needs leave its cached lines, only those slices take new lines (the others keep
// theirs, copied from the cache): a small step encodes what entered.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <variant>
#include <vector>

#include "partition/partition.h"
#include "render/blend.h"
#include "render/classification.h"
#include "render/intermediate_image.h"
#include "render/rle.h"
#include "view/factorization.h"

namespace sw {

// Where a rank's classified voxels come from: dense arrays, or its own storage.
struct ModuleVoxels {
  const uint16_t* classes = nullptr;   // class per voxel of the whole volume, x fastest (null with line_source)
  const uint16_t* normals = nullptr;   // normal code per voxel, x fastest, or null (needed for shading)
  std::array<int, 3> dims{0, 0, 0};    // volume size x, y, z (voxels); always required
  LineSource line_source;              // optional: line (j, k) of the module (rle.h); lines the rank does not
                                       // store must come back empty (i_begin == i_end)
  std::function<Range(int k)> stored_lines;  // optional, with line_source: the voxel lines along the partition's
                                       // cut axis that it holds in slice k (they must hold the module's needs);
                                       // the encoding keeps no other line, and a slice that leaves its cached
                                       // lines takes all of these (it then lasts as long as they do)
};

struct ModuleRenderOptions {
  float ert_threshold = 1.0f;          // early ray termination at alpha >= this; 1 = exact
  float min_opacity = 0.0f;            // opacity at or below this is transparent; 0 = exact
  bool shading = false;                // gradient shading (the classification table must be built shaded)
  int halo_margin = 0;                 // extra voxel lines encoded on each side of `needed` (cache reuse)
  BlendMode blend = BlendMode::composite;  // projection modes (blend.h): unshaded, 2 channels, their own
                                           // encoding, projection FrameTables; blend_ert() replaces ert_threshold
};

// Per-frame work and time of one module.
struct ModuleRenderStats {
  double encode_ms = 0;                // run-length encoding (0 when the cache served)
  double composite_ms = 0;             // slices -> partial intermediate image
  bool encoded = false;                // this frame (re-)encoded
  uint64_t voxels_composited = 0;      // samples blended
  uint64_t pixels_skipped_opaque = 0;  // pixel visits saved by early termination
  size_t rle_bytes = 0;                // size of the cached encoding
  uint64_t stored_voxels = 0;          // voxels covered by the encoding (transparent or not)
};

// Replicated residency: module `rank` rendered straight from an encoding of the
// whole volume along the view's principal axis. The window's pixels take the
// module's slices exactly as from the module's own encoding (the halo lines it
// would hold are simply there), so the result is the same bit for bit. Volume
// blocks (Compositing::over) own their samples line by line and need their own
// encoding (ModuleRenderer): renders_from_whole_encoding is false for them.
// `written`, when given, makes the frame-to-frame reuse of `out` cheap: on entry it must
// say where `out` may hold non-zero pixels as the previous call with it left them (any
// other state: its rows cleared, which clears `out` whole); only there is `out` cleared
// (not the whole window: a full image per frame), and it leaves holding every pixel this
// call wrote (the warp's `content`, render/warp.h), or every pixel of the window in a
// projection mode (its composite does not track what it writes).
bool renders_from_whole_encoding(const Partition& part);
void render_module_from(const AnyRle& whole, const ViewFactorization& f, const Partition& part, int rank,
                        const ClassificationTable& table, const FrameTables& frame,
                        const ModuleRenderOptions& options, IntermediateImage& out, ModuleRenderStats* stats,
                        RowSpans* written = nullptr);

// ModuleRenderer Definition: one rank's encoding cache and scratch, kept across frames.
class ModuleRenderer {
 public:
  // Renders module `rank` of `part` for view factorization f into `out`
  // (reset to the module's window, 2 channels for a grey table or a projection, else 4).
  // `table_version` identifies the classification table: change it whenever
  // the table (transfer function, shading) changes so the cache re-encodes.
  // `written`: as render_module_from's (only where the last frame wrote is `out` cleared, and the
  // spans then hold every pixel this frame wrote).
  void render(const ViewFactorization& f, const Partition& part, int rank, const ModuleVoxels& voxels,
              const ClassificationTable& table, uint64_t table_version, const FrameTables& frame,
              const ModuleRenderOptions& options, IntermediateImage& out, ModuleRenderStats* stats = nullptr,
              RowSpans* written = nullptr);

  // The encoding render() would make first, and no compositing. Returns whether it encoded (the cache
  // did not hold the module), with the time in *encode_ms.
  bool prepare(const ViewFactorization& f, const Partition& part, int rank, const ModuleVoxels& voxels,
               const ClassificationTable& table, uint64_t table_version, const ModuleRenderOptions& options,
               double* encode_ms = nullptr);
  // The same encoding made a part at a time, for the modules of an axis the view has not turned to yet
  // (Engine::place_modules_ahead: the frame which turns then finds them encoded, and no frame before it
  // encodes them whole). Each call encodes the next slices of the module, in order, at most
  // `max_slices` of them and none at or past `k_stored` (the voxels must be stored before that), into an
  // encoding under construction; the cache becomes it when its last slice is in (it stays as it was
  // until then). A call for another module, axis or classification, or one whose needs left the lines
  // encoded so far, starts it again. Returns the module's slices still to encode (0: the cache holds the
  // module), with the time in *encode_ms.
  int prepare_part(const ViewFactorization& f, const Partition& part, int rank, const ModuleVoxels& voxels,
                   const ClassificationTable& table, uint64_t table_version, const ModuleRenderOptions& options,
                   int k_stored, int max_slices, double* encode_ms = nullptr);

  // Drops the cached encoding (e.g. when the voxels themselves changed).
  void invalidate();

  // The cached encoding's size in bytes, and the one under construction's (0 when none).
  size_t rle_bytes() const;

 private:
  // What the cached encoding covers.
  struct Key {
    int axis_k = -1;                   // principal axis it was encoded for (-1: nothing cached)
    CutAxis cut = CutAxis::v;          // which index the line ranges restrict (i for u, j for v)
    Range slices;                      // slices stored
    std::vector<Range> lines;          // per slice (k - slices.lo): lines stored
    uint64_t table_version = 0;        // classification it was built with
    float min_opacity = -1;            // transparency threshold it was built with
    bool shaded = false;               // VoxelShaded records
    BlendMode blend = BlendMode::composite;  // which voxels it keeps (blend_visibility)
  };
  static bool same_options(const Key& key, const ViewFactorization& f, const Partition& part, uint64_t table_version,
                           const ModuleRenderOptions& o);
  static bool covers(const Key& key, const ViewFactorization& f, const Partition& part, const Module& m,
                     uint64_t table_version, const ModuleRenderOptions& o, int k_end);
  bool covers(const ViewFactorization& f, const Partition& part, const Module& m, uint64_t table_version,
              const ModuleRenderOptions& o) const {
    return covers(key_, f, part, m, table_version, o, m.slices.hi);
  }
  bool lacks_little(const Module& m) const;  // prepare_part(): the cached encoding holds most of m's lines
  static Key key_for(const ViewFactorization& f, const Partition& part, const Module& m, uint64_t table_version,
                     const ModuleRenderOptions& o);
  static void check_inputs(const ViewFactorization& f, const Partition& part, int rank, const ModuleVoxels& voxels,
                           const ModuleRenderOptions& options);
  void encode(const ViewFactorization& f, const Partition& part, const Module& m, const ModuleVoxels& voxels,
              const ClassificationTable& table, uint64_t table_version, const ModuleRenderOptions& o);
  template <class Voxel>
  void composite(const RleVolume<Voxel>& rle, const ViewFactorization& f, const Partition& part, const Module& m,
                 const FrameTables& frame, const ModuleRenderOptions& o, IntermediateImage& out,
                 ModuleRenderStats* st, RowSpans* written);

  Key key_;                                                                    // coverage of rle_
  std::variant<std::monostate, RleVolume<VoxelUnshaded>, RleVolume<VoxelShaded>> rle_;  // the cached encoding
  Key pending_key_;                                                            // prepare_part(): what the encoding
  std::variant<std::monostate, RleVolume<VoxelUnshaded>, RleVolume<VoxelShaded>> pending_;  //   under construction
  int pending_end_ = 0;                                                        //   covers, its slices so far
  Range pending_span_;                                                         //   and (cut v) its lines j
  std::vector<float> saved_;                                                   // volume blocks: pixels put back after a slice
};

}  // namespace sw
