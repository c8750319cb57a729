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
class WakeSignal {
 public:
  virtual ~WakeSignal() = default;
  virtual void wake() = 0;  // root: wake every other rank
  virtual void wait() = 0;  // others: block until the root wakes them
};

// IdleWait Definition: the settings of one idle-friendly broadcast.
struct IdleWait {
  WakeSignal* wake = nullptr;  // raised by the root before the broadcast; null: the communicator's own wait
  int poll_us = 500;           // without `wake` under MPI: sleep between tests of the pending broadcast (us)
};

}  // namespace sw
