// module_exchange.h: the distributed residency's repartition: rebuild every rank's module store
// when the partition needs voxels a rank does not hold, moving only what changed.
//
// Repartition only when some rank's module needs a voxel it does not store;
// then each rank keeps the slices whose stored lines still hold the module's,
// stores the others widened by a margin (hysteresis: an orbit's small steps then
// move nothing, and a step that does moves only the slices its lines left), and
// only the voxels whose holder changed move (module_store.h: sender and receiver
// walk the receiver's new layout).
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "comm/communicator.h"
#include "distribution/module_store.h"

namespace sw {

// Scratch the exchange reuses from one repartition to the next.
// Each destination's voxels are packed straight into `send` and each source's are read in
// place from `recv` (update_store(VoxelStream)): an axis switch moves 15-24 MiB at P = 2,
// and the per-destination vectors and per-source copies were two more passes over all of it.
struct ExchangeBuffers {
  std::vector<size_t> send_counts;   // bytes per destination
  StoreSlice send;                   // the destinations' voxels back to back (grown without zero-filling)
  std::vector<uint8_t> recv;         // received blocks
  std::vector<size_t> recv_counts;   // bytes per source
  std::vector<VoxelStream> received; // per source rank: its block of recv
};

// What one exchange did on this rank.
struct ExchangeResult {
  bool repartitioned = false;  // the stores were rebuilt (collective: the same on every rank)
  uint64_t bytes_sent = 0;     // voxel bytes this rank sent
};

// What a repartition may store beyond a module's needs. Always `margin` voxel lines either side
// (next_layout). Beyond that, when `room` is given and says every rank has room for it, each rank keeps
// what it stored as well (grown_layout): a budget that allows more then holds the lines of every view
// seen so far, up to a full copy, and an orbit's second pass moves nothing.
struct StoreBudget {
  int margin = 0;
  // Collective, called only by a repartition (every rank calls it alike): the bytes every rank may still
  // add (the least over ranks). Empty: the stores stay within the margin.
  std::function<int64_t()> room;
};

// Resident bytes a stored voxel costs at most: 4 in the store, 4/32 in its segment summary
// (module_store.h), 4 in its module's run-length encoding (rle.h VoxelShaded) and a share of its runs.
constexpr int64_t kStoredVoxelBytes = 10;

// Collective (budget.room). Every rank's `next` grown by what it stores (grown_layout) when the largest
// growth fits in the room every rank has; returns whether it did. exchange_modules' growth, and that of
// the moves ahead of a turn (Engine::move_part_ahead).
bool keep_stored_within(const StoreBudget& budget, const std::vector<StoreLayout>& stored,
                        std::vector<StoreLayout>& next);

// Collective. `layouts` holds every rank's current store layout (updated);
// `store` is this rank's store (rebuilt when a module needs unstored voxels).
// With `crop`, voxels outside its crop box are neither stored nor moved (layout_of).
ExchangeResult exchange_modules(Communicator& comm, const HomeSlab& home, const Partition& part,
                                const ViewFactorization& f, const StoreBudget& budget,
                                std::vector<StoreLayout>& layouts, ModuleStore& store, ExchangeBuffers& scratch,
                                const VoxelRegion* crop = nullptr);

// Collective. Every rank's store becomes next[its rank]'s, moving only the voxels whose holder changes
// (exchange_modules' second half, for layouts chosen by the caller: a part of an axis's modules ahead
// of the turn to it). `layouts` (every rank's current) becomes `next`. Returns the voxel bytes this rank sent.
uint64_t move_to_layouts(Communicator& comm, const HomeSlab& home, std::vector<StoreLayout> next,
                         std::vector<StoreLayout>& layouts, ModuleStore& store, ExchangeBuffers& scratch);

}  // namespace sw
