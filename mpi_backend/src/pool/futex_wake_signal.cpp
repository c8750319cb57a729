// futex_wake_signal.cpp: the shared counter's set-up, wake and wait.
#include "pool/futex_wake_signal.h"

#include "pool/shared_futex.h"

#include <unistd.h>

#include <chrono>
#include <climits>
#include <stdexcept>
#include <string>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace sw {

namespace {


inline void cpu_relax() {
#if defined(__x86_64__)
  _mm_pause();
#endif
}

}  // namespace

// seen_ starts at 0, the fresh page's value, never at a read of the counter: rank 0 may leave
// make_futex_wake_signal's last barrier and wake() before another rank constructs its signal,
// and a rank that read 2 here would wait for a second wake-up that never comes (CI hung so).
FutexWakeSignal::FutexWakeSignal(uint32_t* counter, SharedPage mapping, int spin_us)
    : mapping_(std::move(mapping)), counter_(counter), seen_(0), spin_us_(spin_us) {}


// The counter moves by two per broadcast: +1 "get ready" (wake_early: a request has arrived and
// rank 0 is screening it) and +1 "go" (wake: the broadcast follows), or +2 at once without an
// early wake-up. A waiter woken early spins on the counter (pause, no system call, nothing for
// an SMT sibling to share) for the go, which comes within rank 0's screening of the request
// (100-200 us), instead of waiting inside MPI's broadcast, whose progress loop took a third off
// rank 0's screening on this host; after kReadySpinUs it sleeps again until the go.
void FutexWakeSignal::raise(uint32_t steps) {
  __atomic_fetch_add(counter_, steps, __ATOMIC_RELEASE);
  futex_wake_all(counter_);
}

// Whichever of wake_early and wake flips the flag first raises "get ready"; wake then raises the
// go. (wake() may take the flag just before wake_early's raise lands: the two steps then land in
// the other order, and the waiter simply sees the go a moment later.)
void FutexWakeSignal::wake_early() {
  if (!early_.exchange(true, std::memory_order_acq_rel)) raise(1);
}

void FutexWakeSignal::wake() { raise(early_.exchange(false, std::memory_order_acq_rel) ? 1 : 2); }

void FutexWakeSignal::wait() {
  // One wake-up per request: consume the next one (the counter may already be past it).
  const uint32_t go = seen_ + 2, ready = seen_ + 1;
  auto at_least = [&](uint32_t v) { return int32_t(__atomic_load_n(counter_, __ATOMIC_ACQUIRE) - v) >= 0; };
  auto spin_until = [&](uint32_t v, int us) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::microseconds(us);
    while (!at_least(v) && std::chrono::steady_clock::now() < until)
      for (int n = 0; n < 64 && !at_least(v); ++n) cpu_relax();
  };
  if (spin_us_ > 0) spin_until(ready, spin_us_);
  bool spun_ready = false;  // spun once on "get ready" already
  while (!at_least(go)) {
    const uint32_t now = __atomic_load_n(counter_, __ATOMIC_ACQUIRE);
    if (int32_t(now - go) >= 0) break;
    if (!spun_ready && int32_t(now - ready) >= 0) {  // woken early: the go is near
      spun_ready = true;
      spin_until(go, kReadySpinUs);
      continue;
    }
    futex_wait(counter_, now);  // returns at once when the counter moved meanwhile (EAGAIN)
  }
  seen_ = go;
}

std::unique_ptr<WakeSignal> make_futex_wake_signal(Communicator& comm, int spin_us) {
  if (comm.size() == 1 || !comm.same_host()) return nullptr;
  const std::string name = comm.rank() == 0 ? "/shearwater-wake-" + std::to_string(::getpid()) : "";
  std::string error;
  SharedPage page = map_shared_page(comm, name, sizeof(uint32_t), &error);
  if (!page.data())
    throw std::runtime_error("wake signal: its shared memory could not be mapped on some rank" +
                             (error.empty() ? std::string() : ": " + error));
  auto* counter = static_cast<uint32_t*>(page.data());
  return std::make_unique<FutexWakeSignal>(counter, std::move(page), spin_us);
}

}  // namespace sw
