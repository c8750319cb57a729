// replica.cpp: gathering the home slabs into three axis orders; encodings now and in the background.
#include "distribution/replica.h"

#include <pthread.h>
#include <sched.h>

#include <algorithm>
#include <cstring>
#include <stdexcept>

#include "distribution/module_store.h"

namespace sw {

namespace {

// Object axes (i, j) of principal axis k: the cyclic permutation of view/factorization.h.
int axis_i_of(int k) { return (k + 1) % 3; }
int axis_j_of(int k) { return (k + 2) % 3; }

// dst[(k * nj + j) * ni + i] = src voxel (x, y, z) with (i, j, k) the permutation
// of axis k. Walked in tiles of the source's (x, y) plane so that both the
// reads (x fastest) and the writes (i fastest) stay within a few cache lines.
void permute(const std::vector<uint32_t>& src, std::array<int, 3> d, int k_axis, std::vector<uint32_t>* dst) {
  const int nx = d[0], ny = d[1], nz = d[2];
  dst->resize(src.size());
  uint32_t* out = dst->data();
  constexpr int T = 32;  // tile edge (voxels)
  for (int z = 0; z < nz; ++z)
    for (int y0 = 0; y0 < ny; y0 += T)
      for (int x0 = 0; x0 < nx; x0 += T) {
        const int y1 = std::min(ny, y0 + T), x1 = std::min(nx, x0 + T);
        for (int y = y0; y < y1; ++y) {
          const uint32_t* row = src.data() + (size_t(z) * ny + y) * nx;
          if (k_axis == 0) {  // k = x, i = y, j = z: word (x * nz + z) * ny + y
            for (int x = x0; x < x1; ++x) out[(size_t(x) * nz + z) * ny + y] = row[x];
          } else {            // k = y, i = z, j = x: word (y * nx + x) * nz + z
            for (int x = x0; x < x1; ++x) out[(size_t(y) * nx + x) * nz + z] = row[x];
          }
        }
      }
}

// The background thread yields to every other runnable thread on its core.
void lower_to_idle_priority() {
  sched_param p{};
  p.sched_priority = 0;
  pthread_setschedparam(pthread_self(), SCHED_IDLE, &p);  // best effort: stays normal if refused
}

}  // namespace

size_t VolumeReplica::bytes_for(std::array<int, 3> d) { return 3 * size_t(d[0]) * d[1] * d[2] * sizeof(uint32_t); }

VolumeReplica::VolumeReplica(Communicator& comm, const HomeSlab& home) : dims_(home.dims) {
  // This rank's slab as records, slice by slice (x fastest): exactly its part of the z order.
  std::vector<uint32_t> mine(home.classes.size());
  for (size_t n = 0; n < mine.size(); ++n) mine[n] = pack_voxel(home.classes[n], home.normals[n]);
  // Home slabs are contiguous z ranges in rank order, so the gather is the z order.
  std::vector<uint8_t> all;
  std::vector<size_t> counts;
  comm.gatherv(mine.data(), mine.size() * sizeof(uint32_t), 0, all, counts);
  std::vector<uint32_t>().swap(mine);
  comm.broadcast(all, 0);
  const size_t voxels = size_t(dims_[0]) * dims_[1] * dims_[2];
  if (all.size() != voxels * sizeof(uint32_t))
    throw std::runtime_error("replica: gathered " + std::to_string(all.size()) + " bytes, expected " +
                             std::to_string(voxels * sizeof(uint32_t)));
  order_[2].resize(voxels);
  std::memcpy(order_[2].data(), all.data(), all.size());
  std::vector<uint8_t>().swap(all);
  permute(order_[2], dims_, 0, &order_[0]);
  permute(order_[2], dims_, 1, &order_[1]);
}

VolumeReplica::~VolumeReplica() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  changed_.notify_all();
  if (worker_.joinable()) worker_.join();
}

size_t VolumeReplica::bytes() const {
  size_t n = 0;
  for (const auto& o : order_) n += o.size() * sizeof(uint32_t);
  std::lock_guard<std::mutex> lock(mutex_);
  for (const Slot& s : slots_)
    std::visit([&](const auto& r) {
      if constexpr (!std::is_same_v<std::decay_t<decltype(r)>, std::monostate>) n += r.bytes();
    }, s.rle);
  return n;
}

LineSource VolumeReplica::line_source(int k) const {
  const int ni = dims_[axis_i_of(k)], nj = dims_[axis_j_of(k)];
  const uint32_t* base = order_[k].data();
  return [base, ni, nj](int j, int kk) {
    LineData d;
    // uint32 record = two uint16 (class, normal) on a little-endian host: stride 2.
    d.cls = reinterpret_cast<const uint16_t*>(base + (size_t(kk) * nj + j) * ni);
    d.nrm = d.cls + 1;
    d.stride = 2;
    d.i_begin = 0;
    d.i_end = ni;
    return d;
  };
}

AnyRle VolumeReplica::encode_axis(int k, const EncodingKey& key) const {
  EncodeInput in;
  in.dims = dims_;
  in.alpha = &key.alpha;
  in.min_opacity = key.min_opacity;
  in.axis_k = k;
  in.line_source = line_source(k);
  if (key.shaded) return encode_rle<VoxelShaded>(in);
  return encode_rle<VoxelUnshaded>(in);
}

const AnyRle* VolumeReplica::encoding(int k, uint64_t version) const {
  std::lock_guard<std::mutex> lock(mutex_);
  const Slot& s = slots_[k];
  return s.version == version && !s.busy ? &s.rle : nullptr;
}

const AnyRle& VolumeReplica::encode_now(int k, const EncodingKey& key) {
  std::unique_lock<std::mutex> lock(mutex_);
  latest_ = std::max(latest_, key.version);
  Slot& s = slots_[k];
  // The background thread may be on this very axis: its result is what we need.
  changed_.wait(lock, [&] { return !s.busy; });
  if (s.version == key.version) return s.rle;
  s.busy = true;
  lock.unlock();
  AnyRle r = encode_axis(k, key);
  lock.lock();
  s.rle = std::move(r);
  s.version = key.version;
  s.busy = false;
  changed_.notify_all();
  return s.rle;
}

void VolumeReplica::schedule_background(const EncodingKey& key) {
  std::lock_guard<std::mutex> lock(mutex_);
  latest_ = std::max(latest_, key.version);
  bool missing = false;
  for (const Slot& s : slots_) missing = missing || s.version != key.version;
  if (!missing) return;
  if (job_ && job_->version == key.version) return;
  job_ = std::make_unique<EncodingKey>(key);
  if (!worker_.joinable()) worker_ = std::thread([this] { background_loop(); });
  changed_.notify_all();
}

void VolumeReplica::wait_background() const {
  std::unique_lock<std::mutex> lock(mutex_);
  changed_.wait(lock, [&] { return !job_ && !working_; });
}

void VolumeReplica::background_loop() {
  lower_to_idle_priority();
  std::unique_lock<std::mutex> lock(mutex_);
  while (true) {
    changed_.wait(lock, [&] { return stop_ || job_ != nullptr; });
    if (stop_) return;
    const EncodingKey key = std::move(*job_);
    job_.reset();
    working_ = true;
    // A newer classification (a new job, or one the caller encodes itself) supersedes this one.
    for (int k = 0; k < 3 && !stop_ && !job_ && key.version == latest_; ++k) {
      Slot& s = slots_[k];
      if (s.busy || s.version == key.version) continue;
      s.busy = true;
      lock.unlock();
      AnyRle r = encode_axis(k, key);
      lock.lock();
      s.busy = false;
      // Kept unless a newer classification has been asked for meanwhile: the
      // caller only ever reads slots of the newest one, so this never replaces
      // an encoding in use.
      if (key.version == latest_) {
        s.rle = std::move(r);
        s.version = key.version;
      }
      changed_.notify_all();
    }
    working_ = false;
    changed_.notify_all();
  }
}

}  // namespace sw
