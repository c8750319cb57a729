// replica.cpp: gathering the home slabs into three axis orders; encodings now and in the background.
//
// Locking: the background thread runs at nice 19. Had it shared a mutex with the
// frame path, a preemption while holding it would stall a frame until the
// scheduler got back to it: measured, a 100 ms frame on an idle orbit. So the
// frame path takes no lock: the idle flag is an atomic store, a slot is claimed by
// compare-and-swap (the background thread checks `abandon` between slabs, and the
// frame path sleeps meanwhile, which frees the core for it), and an encoding is
// published by storing its version last. Only a new classification's job goes
// through job_mutex_.
#include "distribution/replica.h"

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <chrono>
#include <stdexcept>
#include <type_traits>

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

// The background thread runs between requests, when the server and the client
// work too: at nice 19 it yields a shared core to them almost entirely.
void lower_priority() {
  ::setpriority(PRIO_PROCESS, static_cast<id_t>(::syscall(SYS_gettid)), 19);  // best effort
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
  for (int k = 0; k < 3; ++k) {
    const int ni = dims_[axis_i_of(k)];
    const size_t lines = order_[k].size() / ni, per_line = (ni + kSegment - 1) / kSegment;
    segments_[k].resize(lines * per_line);
    for (size_t l = 0; l < lines; ++l) {
      const uint32_t* rec = order_[k].data() + l * ni;
      for (size_t s = 0; s < per_line; ++s) {
        uint32_t lo = 0xffff, hi = 0;
        for (int i = int(s) * kSegment; i < std::min(ni, int(s + 1) * kSegment); ++i) {
          const uint32_t c = rec[i] & 0xffff;
          lo = std::min(lo, c);
          hi = std::max(hi, c);
        }
        segments_[k][l * per_line + s] = lo | (hi << 16);
      }
    }
  }
}

VolumeReplica::~VolumeReplica() {
  {
    std::lock_guard<std::mutex> lock(job_mutex_);
    stop_.store(true);
  }
  job_cv_.notify_all();
  if (worker_.joinable()) worker_.join();
}

size_t VolumeReplica::bytes() const {
  size_t n = 0;
  for (const auto& o : order_) n += o.size() * sizeof(uint32_t);
  for (const auto& s : segments_) n += s.size() * sizeof(uint32_t);
  for (const Slot& s : slots_) n += s.bytes.load(std::memory_order_relaxed);
  return n;
}

LineSource VolumeReplica::line_source(int k) const {
  const int ni = dims_[axis_i_of(k)], nj = dims_[axis_j_of(k)];
  const uint32_t* base = order_[k].data();
  const uint32_t* segs = segments_[k].data();
  const size_t per_line = (ni + kSegment - 1) / kSegment;
  return [base, segs, per_line, ni, nj](int j, int kk) {
    LineData d;
    d.segments = segs + (size_t(kk) * nj + j) * per_line;
    // uint32 record = two uint16 (class, normal) on a little-endian host: stride 2.
    d.cls = reinterpret_cast<const uint16_t*>(base + (size_t(kk) * nj + j) * ni);
    d.nrm = d.cls + 1;
    d.stride = 2;
    d.i_begin = 0;
    d.i_end = ni;
    return d;
  };
}

void VolumeReplica::encode_slab(int k, const EncodingKey& key, int k_begin, int k_end, AnyRle& into) const {
  EncodeInput in;
  in.dims = dims_;
  in.alpha = &key.alpha;
  in.min_opacity = key.min_opacity;
  in.axis_k = k;
  in.k_begin = k_begin;
  in.k_end = k_end;
  in.line_source = line_source(k);
  auto add = [&](auto voxel_tag) {
    using V = decltype(voxel_tag);
    if (!std::holds_alternative<RleVolume<V>>(into)) into = RleVolume<V>{};
    append_slices(std::get<RleVolume<V>>(into), encode_rle<V>(in));
  };
  if (key.shaded) add(VoxelShaded{});
  else add(VoxelUnshaded{});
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
  const Slot& s = slots_[k];
  return s.ready.load(std::memory_order_acquire) == version ? &s.rle : nullptr;
}

void VolumeReplica::claim_for_frame(Slot& s) {
  s.abandon.store(true);
  int expected = 0;
  while (!s.owner.compare_exchange_weak(expected, 2)) {
    expected = 0;
    std::this_thread::sleep_for(std::chrono::microseconds(50));  // the background thread finishes its slab
  }
  s.abandon.store(false);
}

void VolumeReplica::publish(Slot& s, AnyRle&& rle, uint64_t version) {
  s.ready.store(0, std::memory_order_release);  // readers of the old encoding are gone: only newest is read
  s.rle = std::move(rle);
  s.bytes.store(std::visit([](const auto& r) -> size_t {
    if constexpr (std::is_same_v<std::decay_t<decltype(r)>, std::monostate>) return 0;
    else return r.bytes();
  }, s.rle));
  s.ready.store(version, std::memory_order_release);
}

const AnyRle& VolumeReplica::encode_now(int k, const EncodingKey& key) {
  latest_.store(std::max(latest_.load(), key.version));
  Slot& s = slots_[k];
  if (s.ready.load(std::memory_order_acquire) == key.version) return s.rle;
  claim_for_frame(s);
  if (s.ready.load(std::memory_order_acquire) != key.version) publish(s, encode_axis(k, key), key.version);
  s.owner.store(0);
  return s.rle;
}

namespace {

// An encoding as bytes: its header fields, then line_runs, runs, voxels.
template <class Voxel>
void serialize(const RleVolume<Voxel>& r, std::vector<uint8_t>* out) {
  const int64_t head[] = {r.axis_k, r.ni, r.nj, r.nk, r.j_begin, r.j_end, r.k_begin, r.k_end,
                          int64_t(r.stored_voxels), r.max_line_runs, int64_t(r.line_runs.size()),
                          int64_t(r.runs.size()), int64_t(r.voxels.size())};
  auto put = [&](const void* p, size_t n) {
    const auto* b = static_cast<const uint8_t*>(p);
    out->insert(out->end(), b, b + n);
  };
  out->clear();
  put(head, sizeof head);
  put(r.line_runs.data(), r.line_runs.size() * sizeof(uint32_t));
  put(r.runs.data(), r.runs.size() * sizeof(Run));
  put(r.voxels.data(), r.voxels.size() * sizeof(Voxel));
}

template <class Voxel>
RleVolume<Voxel> deserialize(const std::vector<uint8_t>& in) {
  int64_t head[13];
  if (in.size() < sizeof head) throw std::runtime_error("replica: truncated encoding");
  std::memcpy(head, in.data(), sizeof head);
  RleVolume<Voxel> r;
  r.axis_k = int(head[0]), r.axis_i = (r.axis_k + 1) % 3, r.axis_j = (r.axis_k + 2) % 3;
  r.ni = int(head[1]), r.nj = int(head[2]), r.nk = int(head[3]);
  r.j_begin = int(head[4]), r.j_end = int(head[5]), r.k_begin = int(head[6]), r.k_end = int(head[7]);
  r.stored_voxels = uint64_t(head[8]);
  r.max_line_runs = uint32_t(head[9]);
  const size_t nl = size_t(head[10]), nr = size_t(head[11]), nv = size_t(head[12]);
  if (in.size() != sizeof head + nl * sizeof(uint32_t) + nr * sizeof(Run) + nv * sizeof(Voxel))
    throw std::runtime_error("replica: malformed encoding");
  const uint8_t* p = in.data() + sizeof head;
  r.line_runs.resize(nl);
  std::memcpy(r.line_runs.data(), p, nl * sizeof(uint32_t));
  p += nl * sizeof(uint32_t);
  r.runs.resize(nr);
  std::memcpy(r.runs.data(), p, nr * sizeof(Run));
  p += nr * sizeof(Run);
  r.voxels.resize(nv);
  std::memcpy(r.voxels.data(), p, nv * sizeof(Voxel));
  return r;
}

}  // namespace

const AnyRle& VolumeReplica::encode_together(Communicator& comm, int k, const EncodingKey& key) {
  const int P = comm.size();
  if (P == 1) return encode_now(k, key);
  latest_.store(std::max(latest_.load(), key.version));
  Slot& s = slots_[k];
  claim_for_frame(s);  // ready or not on this rank, every rank takes part in the exchange below
  const int nk = dims_[k], me = comm.rank();
  AnyRle mine;
  encode_slab(k, key, int(int64_t(nk) * me / P), int(int64_t(nk) * (me + 1) / P), mine);
  AnyRle whole;
  std::vector<uint8_t> bytes;
  std::visit([&](auto& own) {
    using R = std::decay_t<decltype(own)>;
    if constexpr (!std::is_same_v<R, std::monostate>) {
      R built;
      for (int q = 0; q < P; ++q) {  // an allgather, rank by rank: the slabs in slice order
        if (q == me) serialize(own, &bytes);
        comm.broadcast(bytes, q);
        if (q == me) append_slices(built, own);
        else append_slices(built, deserialize<typename R::Voxel>(bytes));
      }
      whole = std::move(built);
    }
  }, mine);
  publish(s, std::move(whole), key.version);
  s.owner.store(0);
  return s.rle;
}

void VolumeReplica::schedule_background(const EncodingKey& key, std::array<int, 3> order) {
  latest_.store(std::max(latest_.load(), key.version));
  bool missing = false;
  for (const Slot& s : slots_) missing = missing || s.ready.load() != key.version;
  if (!missing) return;
  std::lock_guard<std::mutex> lock(job_mutex_);
  if (job_ && job_->version == key.version) return;
  if (!job_ && working_.load() && working_version_ == key.version) return;
  job_ = std::make_unique<EncodingKey>(key);
  job_axes_ = order;
  job_pending_.store(true);
  if (!worker_.joinable()) worker_ = std::thread([this] { background_loop(); });
  job_cv_.notify_all();
}

void VolumeReplica::set_idle(bool idle) { idle_.store(idle, std::memory_order_release); }

void VolumeReplica::wait_background() const {
  std::unique_lock<std::mutex> lock(job_mutex_);
  job_cv_.wait(lock, [&] { return !job_ && !working_.load(); });
}

void VolumeReplica::background_loop() {
  lower_priority();
  while (true) {
    EncodingKey key;
    std::array<int, 3> axes;
    {
      std::unique_lock<std::mutex> lock(job_mutex_);
      job_cv_.wait(lock, [&] { return stop_ || job_ != nullptr; });
      if (stop_) return;
      key = std::move(*job_);
      axes = job_axes_;
      job_.reset();
      job_pending_.store(false);
      working_version_ = key.version;
      working_.store(true);
    }
    auto superseded = [&] { return job_pending_.load() || key.version != latest_.load() || stopping(); };
    for (int k : axes) {
      if (superseded()) break;
      Slot& s = slots_[k];
      if (s.ready.load(std::memory_order_acquire) == key.version) continue;
      int expected = 0;
      if (!s.owner.compare_exchange_strong(expected, 1)) continue;  // the frame path has it
      // Slabs of about 2^18 voxels: a few tenths of a millisecond each.
      const int ni = dims_[(k + 1) % 3], nj = dims_[(k + 2) % 3], nk = dims_[k];
      const int slab = std::max(1, int((size_t(1) << 18) / std::max<size_t>(1, size_t(ni) * nj)));
      AnyRle built;
      bool done = true;
      for (int k0 = 0; k0 < nk; k0 += slab) {
        // Only between requests; polled, so that the frame path never has to wake this thread.
        while (!idle_.load(std::memory_order_acquire) && !s.abandon.load() && !superseded())
          std::this_thread::sleep_for(std::chrono::microseconds(200));
        if (s.abandon.load() || superseded()) {
          done = false;
          break;
        }
        encode_slab(k, key, k0, std::min(nk, k0 + slab), built);
      }
      if (done && !s.abandon.load() && key.version == latest_.load()) publish(s, std::move(built), key.version);
      s.owner.store(0);
    }
    {
      std::lock_guard<std::mutex> lock(job_mutex_);
      working_.store(false);
    }
    job_cv_.notify_all();
  }
}

bool VolumeReplica::stopping() const { return stop_.load(); }

}  // namespace sw
