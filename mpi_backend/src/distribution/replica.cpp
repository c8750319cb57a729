// replica.cpp: gathering the home slabs into three axis orders; encoding them whole or together.
#include "distribution/replica.h"

#include <algorithm>
#include <cstring>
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

namespace {
size_t rle_bytes(const AnyRle& a) {
  return std::visit([](const auto& r) -> size_t {
    if constexpr (std::is_same_v<std::decay_t<decltype(r)>, std::monostate>) return 0;
    else return r.bytes();
  }, a);
}
}  // namespace

size_t VolumeReplica::bytes() const {
  size_t n = 0;
  for (const auto& o : order_) n += o.size() * sizeof(uint32_t);
  for (const auto& s : segments_) n += s.size() * sizeof(uint32_t);
  for (const Slot& s : slots_) n += rle_bytes(s.rle);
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

AnyRle VolumeReplica::encode_slices(int k, const EncodingKey& key, int k_begin, int k_end) const {
  EncodeInput in;
  in.dims = dims_;
  in.alpha = &key.alpha;
  in.min_opacity = key.min_opacity;
  in.keep_footprint = key.keep_footprint;
  in.axis_k = k;
  in.k_begin = k_begin;
  in.k_end = k_end;
  in.line_source = line_source(k);
  in.region = &key.region;
  if (key.shaded) return encode_rle<VoxelShaded>(in);
  return encode_rle<VoxelUnshaded>(in);
}

const AnyRle* VolumeReplica::encoding(int k, uint64_t version) const {
  return slots_[k].ready == version ? &slots_[k].rle : nullptr;
}

const AnyRle& VolumeReplica::encode_now(int k, const EncodingKey& key) {
  Slot& s = slots_[k];
  if (s.ready != key.version) {
    s.rle = encode_slices(k, key, 0, dims_[k]);
    s.ready = s.partial = key.version;
    s.next_k = dims_[k];
  }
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

// A view of the slices serialized in `in` (RleSlices over the received bytes).
template <class Voxel>
RleSlices<Voxel> received_slices(const std::vector<uint8_t>& in) {
  int64_t head[13];
  if (in.size() < sizeof head) throw std::runtime_error("replica: truncated encoding");
  std::memcpy(head, in.data(), sizeof head);
  RleSlices<Voxel> s;
  s.axis_k = int(head[0]), s.ni = int(head[1]), s.nj = int(head[2]), s.nk = int(head[3]);
  s.j_begin = int(head[4]), s.j_end = int(head[5]), s.k_begin = int(head[6]), s.k_end = int(head[7]);
  s.stored_voxels = uint64_t(head[8]);
  s.max_line_runs = uint32_t(head[9]);
  const size_t nl = size_t(head[10]), nr = size_t(head[11]), nv = size_t(head[12]);
  if (nl == 0 || in.size() != sizeof head + nl * sizeof(uint32_t) + nr * sizeof(Run) + nv * sizeof(Voxel))
    throw std::runtime_error("replica: malformed encoding");
  const uint8_t* p = in.data() + sizeof head;  // every part 4-byte aligned: the header is 104 bytes
  s.line_runs = reinterpret_cast<const uint32_t*>(p);
  s.n_lines = nl - 1;
  s.runs = reinterpret_cast<const Run*>(p + nl * sizeof(uint32_t));
  s.n_runs = nr;
  s.voxels = reinterpret_cast<const Voxel*>(p + nl * sizeof(uint32_t) + nr * sizeof(Run));
  s.n_voxels = nv;
  return s;
}

}  // namespace

// An axis encoded a part at a time grows by appends: without room, each vector doubles
// once it is full, copying what is there and faulting in the new pages in one frame
// (engine 256 at P = 1: a 0.6 ms part took 2-5 ms when its voxels or runs moved).
// Room for the whole axis, from an axis encoded for the same classification: the
// same voxels are stored (up to the gaps of kRunGapMerge, a quarter more allowed),
// the runs may differ more (twice allowed), the lines are every line of the axis.
// Untouched room costs address space only.
template <class R>
void VolumeReplica::reserve_like_sibling(R& built, int k, uint64_t version) const {
  for (int other = 0; other < 3; ++other) {
    if (other == k || slots_[other].ready != version || !std::holds_alternative<R>(slots_[other].rle)) continue;
    const R& like = std::get<R>(slots_[other].rle);
    built.line_runs.reserve(size_t(dims_[axis_j_of(k)]) * dims_[k] + 1);
    built.runs.reserve(2 * like.runs.size());
    built.voxels.reserve(like.voxels.size() + like.voxels.size() / 4);
    return;
  }
}

void VolumeReplica::append_together(Communicator& comm, int k, const EncodingKey& key, int k_end,
                                    const std::vector<double>* work) {
  Slot& s = slots_[k];
  if (s.partial != key.version) {  // a new encoding: nothing of the old one is kept
    s.rle = AnyRle{};
    s.ready = 0;
    s.partial = key.version;
    s.next_k = 0;
  }
  const int P = comm.size(), me = comm.rank(), a = s.next_k, n = k_end - a;
  int lo = a + int(int64_t(n) * me / P), hi = a + int(int64_t(n) * (me + 1) / P);
  if (work && work->size() == size_t(dims_[k]) && P > 1) {  // rank q: from q/P of the work to (q+1)/P
    double total = 0;
    for (int x = a; x < k_end; ++x) total += (*work)[x];
    auto start = [&](int q) {
      if (q == 0) return a;
      if (q == P) return k_end;
      double sum = 0;
      int x = a;
      while (x < k_end && sum + (*work)[x] / 2 < total * q / P) sum += (*work)[x++];
      return x;
    };
    lo = start(me);
    hi = std::max(lo, start(me + 1));
  }
  AnyRle mine = encode_slices(k, key, lo, hi);
  std::vector<uint8_t> bytes;
  std::visit([&](auto& own) {
    using R = std::decay_t<decltype(own)>;
    if constexpr (!std::is_same_v<R, std::monostate>) {
      if (!std::holds_alternative<R>(s.rle)) s.rle = R{};
      R& built = std::get<R>(s.rle);
      const bool fresh = built.line_runs.empty();
      for (int q = 0; q < P; ++q) {  // an allgather, rank by rank: the slabs in slice order
        if (P > 1 && q == me) serialize(own, &bytes);
        if (P > 1) comm.broadcast(bytes, q);
        if (q == me && built.line_runs.empty()) built = std::move(own);
        else if (q == me) append_slices(built, own);
        else append_slices(built, received_slices<typename R::Voxel>(bytes));
        if (fresh && q == 0 && k_end < dims_[k]) reserve_like_sibling(built, k, key.version);
      }
    }
  }, mine);
  s.next_k = k_end;
  if (k_end == dims_[k]) s.ready = key.version;
}

const AnyRle& VolumeReplica::encode_together(Communicator& comm, int k, const EncodingKey& key,
                                             const std::vector<double>* work) {
  // Every rank holds the same encodings, so all take this branch or none.
  if (slots_[k].ready != key.version) append_together(comm, k, key, dims_[k], work);
  return slots_[k].rle;
}

int VolumeReplica::encoded_slices(int k, uint64_t version) const {
  const Slot& s = slots_[k];
  return s.ready == version ? dims_[k] : s.partial == version ? s.next_k : 0;
}

const AnyRle* VolumeReplica::encoded_part(int k, uint64_t version) const {
  return encoded_slices(k, version) > 0 ? &slots_[k].rle : nullptr;
}

bool VolumeReplica::encode_some_together(Communicator& comm, int k, const EncodingKey& key, int slices,
                                         const std::vector<double>* work) {
  Slot& s = slots_[k];
  if (s.ready == key.version) return true;
  const int from = s.partial == key.version ? s.next_k : 0;
  append_together(comm, k, key, std::min(dims_[k], from + std::max(1, slices)), work);
  return s.ready == key.version;
}

}  // namespace sw
