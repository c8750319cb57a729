// module_exchange.cpp: deciding a repartition, packing, one alltoallv, assembling the new store.
#include "distribution/module_exchange.h"

#include <algorithm>
#include <utility>

namespace sw {

// All or none, so that every rank decides alike (the layouts are every rank's knowledge, the room an
// agreed figure).
bool keep_stored_within(const StoreBudget& budget, const std::vector<StoreLayout>& stored,
                        std::vector<StoreLayout>& next) {
  std::vector<StoreLayout> grown;
  grown.reserve(next.size());
  int64_t largest = 0;  // voxels a rank adds beyond what it stores
  for (size_t q = 0; q < next.size(); ++q) {
    grown.push_back(grown_layout(stored[q], next[q]));
    largest = std::max(largest, int64_t(grown[q].voxels()) - int64_t(stored[q].voxels()));
  }
  if (largest * kStoredVoxelBytes > budget.room()) return false;
  next = std::move(grown);
  return true;
}

ExchangeResult exchange_modules(Communicator& comm, const HomeSlab& home, const Partition& part,
                                const ViewFactorization& f, const StoreBudget& budget,
                                std::vector<StoreLayout>& layouts, ModuleStore& store, ExchangeBuffers& b,
                                const VoxelRegion* crop) {
  const int P = comm.size();
  ExchangeResult res;
  // Every rank derives every layout (partitions are deterministic), so all agree without a message.
  for (int q = 0; q < P && !res.repartitioned; ++q)
    res.repartitioned = !covers(layouts[q], layout_of(part.modules[q], part, f, 0, crop));
  if (!res.repartitioned) return res;
  std::vector<StoreLayout> next;
  next.reserve(P);
  for (int q = 0; q < P; ++q) next.push_back(next_layout(layouts[q], part.modules[q], part, f, budget.margin, crop));
  if (budget.room) keep_stored_within(budget, layouts, next);

  res.bytes_sent = move_to_layouts(comm, home, std::move(next), layouts, store, b);
  return res;
}

uint64_t move_to_layouts(Communicator& comm, const HomeSlab& home, std::vector<StoreLayout> next,
                         std::vector<StoreLayout>& layouts, ModuleStore& store, ExchangeBuffers& b) {
  const int P = comm.size(), me = comm.rank();
  uint64_t sent = 0;
  b.send_counts.assign(P, 0);
  b.send.clear();
  for (int q = 0; q < P; ++q) {
    const size_t at = b.send.size();
    if (q != me) append_for_rank(home, next[q], layouts[q], &b.send);
    b.send_counts[q] = (b.send.size() - at) * sizeof(uint32_t);
    sent += b.send_counts[q];
  }
  comm.alltoallv(b.send.data(), b.send_counts, b.recv, b.recv_counts);
  b.received.resize(P);
  size_t at = 0;
  for (int q = 0; q < P; ++q) {
    b.received[q] = {b.recv.data() + at, b.recv_counts[q] / sizeof(uint32_t)};
    at += b.recv_counts[q];
  }
  update_store(store, next[me], home, P, b.received);
  layouts = std::move(next);
  return sent;
}

}  // namespace sw
