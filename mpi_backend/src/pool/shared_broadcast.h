// shared_broadcast.h: a batch's headers from rank 0 to the others through shared memory, rank 0 not waiting.
//
// The serve loop sends each batch's headers (a few hundred bytes) with the wake
// signal and an MPI broadcast (Communicator::broadcast_idle). Rank 0's broadcast
// waits until rank 1 takes part, and under load rank 1 first needs a core (Open
// MPI yields between polls): a fifth of rank 0's CPU at 8 clients went there
// (perf). On one host rank 0 instead writes the headers into a shared slot,
// raises the wake signal and goes on; the other ranks wake on the signal as
// before (the same futex, spin and early wake-up: comm/idle_wait.h), copy the
// headers out and acknowledge them. Rank 0 writes the next batch only once every
// rank acknowledged the last one: it waits (on a futex) only when a rank is a
// whole batch behind, rare since rank 0 collects the batch's replies first.
// Headers larger than the slot go through the MPI broadcast as before (the slot
// says so); without a wake signal, or with a rank on another host, every batch
// does (broadcast_idle).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "comm/communicator.h"
#include "comm/idle_wait.h"

namespace sw {

// SharedBroadcast Definition: rank 0's broadcasts of the serve loop, through a slot every rank maps.
class SharedBroadcast {
 public:
  // Collective. Shared when P > 1, every rank has a wake signal and shares rank 0's host, and the
  // page could be mapped everywhere; else the broadcasts are broadcast_idle's. slot_bytes: the
  // slot's room for one broadcast (address space; untouched pages cost nothing).
  SharedBroadcast(Communicator& comm, const IdleWait& idle, size_t slot_bytes = size_t(256) << 10);
  ~SharedBroadcast();
  SharedBroadcast(const SharedBroadcast&) = delete;
  SharedBroadcast& operator=(const SharedBroadcast&) = delete;

  // Collective, as comm.broadcast_idle(bytes, 0, idle): rank 0's bytes replace the others'.
  void broadcast(std::vector<uint8_t>& bytes);
  bool shared() const { return page_ != nullptr; }  // through the slot (else MPI for every broadcast)
  uint64_t root_waits() const { return root_waits_; }  // rank 0: broadcasts that waited for a rank a batch behind
  uint64_t by_mpi() const { return by_mpi_; }          // broadcasts that went through MPI (slot too small or not shared)

 private:
  struct Page;                 // the shared page's layout (shared_broadcast.cpp)
  Communicator& comm_;
  IdleWait idle_;
  size_t slot_bytes_;          // data room in the page
  size_t page_bytes_ = 0;      // the mapping's length
  Page* page_ = nullptr;       // null: not shared
  uint32_t seq_ = 0;           // broadcasts so far (rank 0: written; others: read)
  uint64_t root_waits_ = 0;    // see root_waits()
  uint64_t by_mpi_ = 0;        // see by_mpi()
};

}  // namespace sw
