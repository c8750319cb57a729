// module_exchange.cpp: deciding a repartition, packing, one alltoallv, assembling the new store.
#include "distribution/module_exchange.h"

#include <cstring>

namespace sw {

ExchangeResult exchange_modules(Communicator& comm, const HomeSlab& home, const Partition& part,
                                const ViewFactorization& f, int margin, std::vector<StoreLayout>& layouts,
                                ModuleStore& store, ExchangeBuffers& b, const VoxelRegion* crop) {
  const int P = comm.size(), me = comm.rank();
  ExchangeResult res;
  // Every rank derives every layout (partitions are deterministic), so all agree without a message.
  for (int q = 0; q < P && !res.repartitioned; ++q)
    res.repartitioned = !covers(layouts[q], layout_of(part.modules[q], part, f, 0, crop));
  if (!res.repartitioned) return res;
  std::vector<StoreLayout> next;
  next.reserve(P);
  for (int q = 0; q < P; ++q) next.push_back(next_layout(layouts[q], part.modules[q], part, f, margin, crop));

  b.out.resize(P);
  b.send_counts.assign(P, 0);
  b.send.clear();
  for (int q = 0; q < P; ++q) {
    b.out[q].clear();
    if (q != me) pack_for_rank(home, next[q], layouts[q], &b.out[q]);
    b.send_counts[q] = b.out[q].size() * sizeof(uint32_t);
    const auto* bytes = reinterpret_cast<const uint8_t*>(b.out[q].data());
    b.send.insert(b.send.end(), bytes, bytes + b.send_counts[q]);
    res.bytes_sent += b.send_counts[q];
  }
  comm.alltoallv(b.send.data(), b.send_counts, b.recv, b.recv_counts);
  b.received.resize(P);
  size_t at = 0;
  for (int q = 0; q < P; ++q) {
    b.received[q].resize(b.recv_counts[q] / sizeof(uint32_t));
    if (b.recv_counts[q]) std::memcpy(b.received[q].data(), b.recv.data() + at, b.recv_counts[q]);
    at += b.recv_counts[q];
  }
  update_store(store, next[me], home, P, b.received);
  layouts = std::move(next);
  return res;
}

}  // namespace sw
