// futex_wake_signal.h: the pool's wake-up signal on one host: a counter in shared memory and a futex.
//
// Between requests the ranks other than 0 must not wait inside an Open MPI
// collective (it busy-polls: comm/idle_wait.h). They sleep on a futex over a
// shared counter instead; rank 0 bumps the counter and wakes them just before
// it broadcasts the request. A sleeping rank costs no CPU, and waking it is
// one system call on each side (measured: the ZeroMQ PUB/SUB channel this
// replaces took 1.5 ms from rank 0's start to rank 1's on a busy 2-core host,
// a third of a 256x256 frame; the futex takes tens of microseconds). A rank
// may first spin for `spin_us` after its last request, so the next frame of an
// orbit, which arrives within a millisecond or two, finds it awake.
//
// The shared page is a POSIX shared-memory object that rank 0 removes as soon
// as every rank has mapped it: nothing is left behind, even by a killed pool.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>

#include "comm/communicator.h"
#include "comm/idle_wait.h"
#include "pool/shared_page.h"

namespace sw {

// FutexWakeSignal Definition: a wake counter shared by the ranks of one host.
class FutexWakeSignal final : public WakeSignal {
 public:
  // `counter` in a shared page, 0 when the page is new; `mapping` the page this rank maps (unmapped with the signal).
  FutexWakeSignal(uint32_t* counter, SharedPage mapping, int spin_us);
  void wake() override;         // rank 0: the next broadcast's go (after wake_early's "get ready", or both at once)
  void wait() override;         // others: until the counter reaches the next go (spinning briefly once it is ready)
  // Rank 0, any thread: "get ready" for the next broadcast now (once: a second call before wake() does nothing).
  void wake_early() override;
  bool woken_early() const override { return early_.load(std::memory_order_acquire); }
  static constexpr int kReadySpinUs = 2000;  // a waiter woken early spins this long for the go, then sleeps

 private:
  void raise(uint32_t steps);   // the counter forward, then wake the sleepers
  SharedPage mapping_;          // the shared page
  uint32_t* counter_;           // the shared wake-up count
  std::atomic<bool> early_{false};  // rank 0: wake_early raised the next broadcast's wake-up already
  uint32_t seen_ = 0;           // the counter's value at the last go this rank consumed (two per broadcast)
  int spin_us_;                 // spin this long before sleeping
};

// Collective. A wake-up signal when P > 1 and every rank shares rank 0's host;
// null otherwise (the communicator's polling wait is then the fallback).
// Throws std::runtime_error when the shared page cannot be made.
std::unique_ptr<WakeSignal> make_futex_wake_signal(Communicator& comm, int spin_us);

}  // namespace sw
