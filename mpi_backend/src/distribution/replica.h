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
// Encodings: the axis a frame needs may be encoded at once by the caller
// (encode_now); the rest by a background thread that works only while the
// rank is between requests (set_idle), a slab of slices at a time (about
// 0.3 ms each), so it fills the time the server and the client spend on each
// frame and never holds a request up by more than one slab. An axis switch
// then finds its encoding ready and costs no more than any other frame. (A
// thread at SCHED_IDLE priority instead got almost no time on a 2-core host
// in an orbit: the axes were still missing 30 frames later.) A classification
// change makes the old encodings stale and stops work for the old one.
#pragma once

#include <array>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "comm/communicator.h"
#include "distribution/home_slab.h"
#include "render/rle.h"

namespace sw {

// The classification an encoding is built for (rle.h EncodeInput's inputs).
struct EncodingKey {
  uint64_t version = 0;           // classification version (bumped on every change)
  std::vector<float> alpha;       // class -> opacity (a copy: the job outlives the caller's table)
  float min_opacity = 0;          // opacity at or below this is transparent
  bool shaded = false;            // VoxelShaded records (normals kept)
};

// VolumeReplica Definition
class VolumeReplica {
 public:
  // Collective: every rank's home slab to every rank, then the three orders.
  VolumeReplica(Communicator& comm, const HomeSlab& home);
  ~VolumeReplica();
  VolumeReplica(const VolumeReplica&) = delete;
  VolumeReplica& operator=(const VolumeReplica&) = delete;

  // Bytes a replica of a volume of `dims` takes before any encoding.
  static size_t bytes_for(std::array<int, 3> dims);
  size_t bytes() const;             // the orders plus the encodings held

  std::array<int, 3> dims() const { return dims_; }
  // Lines of the axis-k order (rle.h LineSource), for encoding a module's lines.
  LineSource line_source(int axis_k) const;

  // The encoding of axis k for classification `version`, or null while there
  // is none (valid until a later classification is encoded; never waits).
  const AnyRle* encoding(int axis_k, uint64_t version) const;
  // Encodes axis k now, on the calling thread, unless it is ready (taking it
  // over from the background thread, which lets go within one slab).
  const AnyRle& encode_now(int axis_k, const EncodingKey& key);
  // Collective: the same, with the work split: each rank encodes its share of the
  // slices and the ranks exchange their run-length encoded slabs (far fewer bytes
  // than the voxels they describe), then append them in slice order.
  const AnyRle& encode_together(Communicator& comm, int axis_k, const EncodingKey& key);
  // Hands the axes not yet encoded for key.version to the background thread in
  // the order given (the axis in use, then the one the view is nearest to).
  void schedule_background(const EncodingKey& key, std::array<int, 3> order = {0, 1, 2});
  // The rank is between requests (true) or serving one (false): the background
  // thread works only in the first state. A store, no lock.
  void set_idle(bool idle);
  // Blocks until the background thread has nothing left (tests, benchmarks).
  void wait_background() const;

 private:
  // Slot Definition: one axis's encoding. The frame path reads it without a lock
  // (see the top of replica.cpp): ownership is claimed by compare-and-swap, and an
  // encoding is published by storing its version after it is complete.
  struct Slot {
    std::atomic<uint64_t> ready{0};   // classification version of `rle` once complete (0: none)
    std::atomic<int> owner{0};        // 0 free, 1 the background thread, 2 the frame path
    std::atomic<bool> abandon{false}; // the frame path wants it: the background thread lets go
    std::atomic<size_t> bytes{0};     // size of `rle`
    AnyRle rle;                       // the encoding (written only by its owner)
  };
  AnyRle encode_axis(int axis_k, const EncodingKey& key) const;
  // Appends slices [k_begin, k_end) of axis k to `into` (rle.h append_slices).
  void encode_slab(int axis_k, const EncodingKey& key, int k_begin, int k_end, AnyRle& into) const;
  void claim_for_frame(Slot& s);    // takes the slot over from the background thread (waits a slab at most)
  void publish(Slot& s, AnyRle&& rle, uint64_t version);
  void background_loop();
  bool stopping() const;            // the destructor has asked the thread to end

  std::array<int, 3> dims_{0, 0, 0};           // volume size x, y, z
  std::array<std::vector<uint32_t>, 3> order_; // per principal axis: records in (k, j, i) order
  std::array<std::vector<uint32_t>, 3> segments_;  // per axis and line: class min | max << 16 of each
                                                   // kSegment voxels (rle.h LineData::segments)
  std::array<Slot, 3> slots_;                  // per principal axis
  std::atomic<bool> idle_{false};              // the rank is between requests (a replica is made inside one)
  std::atomic<uint64_t> latest_{0};            // newest classification version asked for (frame path writes)
  mutable std::mutex job_mutex_;               // guards job_, job_axes_, stop_ (touched once per classification)
  mutable std::condition_variable job_cv_;     // a job arrived, or the thread finished one
  std::unique_ptr<EncodingKey> job_;           // the classification the background thread should encode
  std::array<int, 3> job_axes_{0, 1, 2};       // in this order
  std::atomic<bool> job_pending_{false};       // job_ is set (read without the lock between slabs)
  std::atomic<bool> working_{false};           // the background thread holds a job
  std::atomic<bool> stop_{false};              // the destructor asks the thread to end
  uint64_t working_version_ = 0;               // the classification of the job in hand (under job_mutex_)
  std::thread worker_;                         // background encoder
};

}  // namespace sw
