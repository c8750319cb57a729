// shared_broadcast_check.cpp: the serve loop's shared-slot broadcast (pool/shared_broadcast.h) under real MPI
// with the futex wake signal, as swpool runs it: every broadcast intact and in order (those larger than the
// slot through MPI), rank 0 not waiting for a late reader, ranks waiting 300 ms asleep.
#include <time.h>

#include <chrono>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "comm/mpi_comm.h"
#include "pool/futex_wake_signal.h"
#include "pool/shared_broadcast.h"

namespace {

using Clock = std::chrono::steady_clock;

double thread_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

double ms_since(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }

// The n-th broadcast: every 7th larger than the 4 KiB slot, every 11th empty.
std::vector<uint8_t> batch_of(int n) {
  const size_t len = n % 11 == 0 ? 0 : n % 7 == 0 ? 5000 + n : 1 + (n * 37) % 900;
  std::vector<uint8_t> b(len);
  for (size_t i = 0; i < len; ++i) b[i] = static_cast<uint8_t>((i * 13 + n * 7) & 0xff);
  return b;
}

void check(bool ok, const std::string& what) {
  if (!ok) throw std::runtime_error(what);
}

int run(sw::Communicator& comm) {
  const int P = comm.size(), me = comm.rank();
  std::unique_ptr<sw::WakeSignal> wake = sw::make_futex_wake_signal(comm, 0);
  sw::SharedBroadcast bcast(comm, sw::IdleWait{wake.get(), 500}, 4096);
  check(bcast.shared() == (P > 1), "shared only when P > 1 (one host)");
  constexpr int kBroadcasts = 2000;
  int too_big = 0;
  for (int n = 1; n <= kBroadcasts; ++n) {
    std::vector<uint8_t> b = me == 0 ? batch_of(n) : std::vector<uint8_t>(9, 0xEE);
    too_big += batch_of(n).size() > 4096;
    if (me == 0 && wake && n % 3 == 0) wake->wake_early();
    bcast.broadcast(b);
    check(b == batch_of(n), "broadcast " + std::to_string(n) + " differs");
  }
  check(bcast.by_mpi() == static_cast<uint64_t>(P > 1 ? too_big : kBroadcasts), "broadcasts through MPI");
  if (P == 1) return 0;
  comm.barrier();  // every rank has read every broadcast: the slot is free
  const uint64_t waits_before = bcast.root_waits();  // rank 0 ran ahead of the loop above at times (allowed)
  // A reader 200 ms late: rank 0's broadcast returns at once; the others sleep meanwhile.
  std::vector<uint8_t> b = batch_of(5);
  if (me == 0) {
    const auto t = Clock::now();
    bcast.broadcast(b);
    const double ms = ms_since(t);
    bool waited = bcast.root_waits() != waits_before;  // reported after the next broadcast (no rank left hanging)
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    b = batch_of(6);
    bcast.broadcast(b);
    check(ms < 50, "rank 0 waited " + std::to_string(ms) + " ms for a late reader");
    check(!waited, "rank 0 waited for the slot");
  } else {
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    bcast.broadcast(b);
    check(b == batch_of(5), "late read differs");
    const double cpu = thread_cpu_ms();
    const auto t = Clock::now();
    bcast.broadcast(b);  // rank 0 sleeps about 100 ms more first
    const double waited = ms_since(t), used = thread_cpu_ms() - cpu;
    check(b == batch_of(6), "idle read differs");
    check(waited > 50, "did not wait for rank 0");
    check(used < 0.1 * waited + 5, "used " + std::to_string(used) + " ms CPU in " + std::to_string(waited) +
                                       " ms idle");
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  sw::MpiSession session(&argc, &argv);
  auto world = sw::MpiComm::world();
  int failures = 0;
  try {
    failures = run(*world);
  } catch (const std::exception& e) {
    failures = 1;
    std::fprintf(stderr, "shared_broadcast_check rank %d/%d: %s\n", world->rank(), world->size(), e.what());
  }
  const int64_t all = world->allreduce(int64_t(failures), sw::ReduceOp::sum);
  if (world->rank() == 0)
    std::printf("shared_broadcast_check P=%d: %s (%lld failures)\n", world->size(), all ? "FAILED" : "ok",
                (long long)all);
  return all ? 1 : 0;
}
