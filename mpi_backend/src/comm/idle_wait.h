// idle_wait.h: how ranks wait, without burning CPU, for a broadcast whose root may be idle for long.
//
// Open MPI's blocking collectives busy-poll: three idle ranks of the pool
// sitting in MPI_Bcast used both cores of the machine. So a rank that may wait
// a long time (the pool between two requests) waits somewhere else first: on a
// WakeSignal the root raises just before it broadcasts, or, without one, on a
// nonblocking broadcast tested every `poll_us`. Communicator::broadcast_idle
// takes these settings; the wake-up channel itself (ZeroMQ in swpool) stays
// outside the communicator.
#pragma once

namespace sw {

// WakeSignal Interface: the root raises it, every other rank blocks on it (no CPU) until then.
//
// One wake-up per broadcast. A signal may also be raised early, from any thread of the
// root, as soon as it knows a broadcast will follow (swpool's client-socket thread, when
// a request arrives): the other ranks then wake while the root is still screening the
// request, and wait outside MPI for the broadcast's own wake(), the go (the futex signal
// spins on its counter, briefly). An early wake-up no broadcast has taken yet is pending;
// a root that goes idle with one pending broadcasts an empty batch (pool/pool_loop.cpp)
// so that no rank is left readied for a request that was refused.
class WakeSignal {
 public:
  virtual ~WakeSignal() = default;
  virtual void wake() = 0;  // root: wake every other rank for the broadcast that follows (the go)
  virtual void wait() = 0;  // others: block until the root wakes them
  virtual void wake_early() {}                   // root, any thread: wake them now for the next broadcast
  virtual bool woken_early() const { return false; }  // root: an early wake-up no broadcast has taken yet
};

// IdleWait Definition: the settings of one idle-friendly broadcast.
struct IdleWait {
  WakeSignal* wake = nullptr;  // raised by the root before the broadcast; null: the communicator's own wait
  int poll_us = 500;           // without `wake` under MPI: sleep between tests of the pending broadcast (us)
};

}  // namespace sw
