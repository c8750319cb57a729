// replica.h: replicated residency: the whole classified volume on every rank, in the three
// principal-axis orders, with their run-length encodings kept for the current classification.
//
// Why: a view that moves changes every rank's module a little, and an axis
// switch changes it completely. In the distributed residency (module_store.h)
// each change moves voxels between ranks and re-encodes the module (40-300 ms
// measured). When the memory budget holds the whole volume on each rank, a
// module is just a window on encodings the rank already has: repartitioning
// costs nothing and the P ranks only split the compositing.
//
// Layout: for principal axis k (permutation i, j as in view/factorization.h),
// voxel (i, j, k) is word (k * nj + j) * ni + i of `order[k]`, each word the
// module store's record (class | normal << 16). Lines along i are contiguous
// in every order, so encoding any axis is a linear scan (the x-fastest volume
// walked along y or z strides through memory: 60 ms instead of 9 ms measured
// on CThead).
//
// Encodings: when the classification changes, the ranks encode the axis in use
// together, each 1/P of its slices, and swap the encoded slabs (encode_together);
// the other two axes follow a part at a time in the frames after it
// (encode_some_together; engine.cpp render_module). Afterwards the view can turn
// anywhere, axis switches included, without a frame waiting for an encoding, and a
// run of new classifications (a TF editor dragging) pays for one axis each (the
// three axes in the classification's first frame made cthead 256 at P = 1 20 ms
// a frame instead of 9). Measured alternatives: a background thread at low
// priority (SCHED_IDLE, nice 10 or 19) got too little time on a busy 2-core host
// (an axis still missing 45 frames into an orbit, a 16 ms frame at the switch); at
// normal priority it slowed the first frames after the change by up to 3x.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "comm/communicator.h"
#include "distribution/home_slab.h"
#include "render/rle.h"

namespace sw {

// The classification an encoding is built for (rle.h EncodeInput's inputs).
struct EncodingKey {
  uint64_t version = 0;           // classification version (bumped on every change)
  std::vector<float> alpha;       // class -> opacity (copied once per classification)
  float min_opacity = 0;          // opacity at or below this is transparent
  bool shaded = false;            // VoxelShaded records (normals kept)
  VoxelRegion region;             // crop box and clip planes (render/crop_clip.h)
  bool keep_footprint = false;    // also the bilinear footprints of visible voxels (render/blend.h: mip, minip)
};

// VolumeReplica Definition
class VolumeReplica {
 public:
  // Collective: every rank's home slab to every rank, then the three orders.
  VolumeReplica(Communicator& comm, const HomeSlab& home);
  VolumeReplica(const VolumeReplica&) = delete;
  VolumeReplica& operator=(const VolumeReplica&) = delete;

  // Bytes a replica of a volume of `dims` takes before any encoding.
  static size_t bytes_for(std::array<int, 3> dims);
  size_t bytes() const;             // the orders plus the encodings held

  std::array<int, 3> dims() const { return dims_; }
  // Lines of the axis-k order (rle.h LineSource), for encoding a module's lines.
  LineSource line_source(int axis_k) const;

  // The encoding of axis k for classification `version`, or null while there is
  // none (valid until the axis is encoded for another classification).
  const AnyRle* encoding(int axis_k, uint64_t version) const;
  // Encodes axis k now unless it is ready.
  const AnyRle& encode_now(int axis_k, const EncodingKey& key);
  // Collective: the same, with the work split: each rank encodes its share of the
  // slices and the ranks exchange their run-length encoded slabs (far fewer bytes
  // than the voxels they describe), then append them in slice order. Slices an
  // earlier encode_some_together() encoded for this classification are kept.
  // `work`: an estimate per slice of axis k (dims()[k] values, the same on every rank): the
  // ranks' shares are of equal work instead of equal slice counts.
  const AnyRle& encode_together(Communicator& comm, int axis_k, const EncodingKey& key,
                                const std::vector<double>* work = nullptr);
  // Collective: the next `slices` slices of axis k together (appended to those done
  // already); true when the axis is ready. A frame's share of an axis it does not use,
  // so that a new classification's frame pays for its own axis only. `work` as for
  // encode_together: the ranks' shares of the slices are of equal work.
  bool encode_some_together(Communicator& comm, int axis_k, const EncodingKey& key, int slices,
                            const std::vector<double>* work = nullptr);
  // Slices [0, n) of axis k encoded for classification `version` so far (dims()[k] when ready).
  int encoded_slices(int axis_k, uint64_t version) const;
  // Those slices' encoding (the whole axis when ready), or null when there are none.
  const AnyRle* encoded_part(int axis_k, uint64_t version) const;

 private:
  struct Slot {
    uint64_t ready = 0;               // classification version of `rle` (0: none)
    uint64_t partial = 0;             // classification version of the slices [0, next_k) `rle` holds
    int next_k = 0;                   //   while the axis is being encoded a part at a time
    AnyRle rle;                       // the encoding
  };
  // The encoding of slices [k_begin, k_end) of axis k.
  AnyRle encode_slices(int axis_k, const EncodingKey& key, int k_begin, int k_end) const;
  // Collective: slices [next_k, k_end) of axis k, each rank its share, appended to the slot.
  void append_together(Communicator& comm, int axis_k, const EncodingKey& key, int k_end,
                       const std::vector<double>* work = nullptr);
  // Room in `built` (axis k's first slices) for the whole axis, sized from another axis
  // encoded for classification `version`, if there is one.
  template <class R>
  void reserve_like_sibling(R& built, int axis_k, uint64_t version) const;

  std::array<int, 3> dims_{0, 0, 0};           // volume size x, y, z
  std::array<std::vector<uint32_t>, 3> order_; // per principal axis: records in (k, j, i) order
  std::array<std::vector<uint32_t>, 3> segments_;  // per axis and line: class min | max << 16 of each
                                                   // kSegment voxels (rle.h LineData::segments)
  std::array<Slot, 3> slots_;                  // per principal axis
};

}  // namespace sw
