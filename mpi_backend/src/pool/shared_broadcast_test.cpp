// shared_broadcast_test.cpp: the serve loop's broadcasts through the shared slot: intact and in order, MPI
// for what does not fit and for a rank on another host, rank 0 not waiting for a slow reader, idle ranks asleep.
#include "pool/shared_broadcast.h"

#include <gtest/gtest.h>
#include <time.h>

#include <chrono>
#include <thread>

#include "comm/loopback_comm.h"
#include "pool/futex_wake_signal.h"

namespace sw {
namespace {

using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

double thread_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

double ms_since(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }

// The n-th broadcast's bytes: n's own length (every 7th larger than a 4 KiB slot, every 11th empty) and content.
std::vector<uint8_t> batch_of(int n) {
  const size_t len = n % 11 == 0 ? 0 : n % 7 == 0 ? 5000 + n : 1 + (n * 37) % 900;
  std::vector<uint8_t> b(len);
  for (size_t i = 0; i < len; ++i) b[i] = static_cast<uint8_t>((i * 13 + n * 7) & 0xff);
  return b;
}

// Forwards to a loopback rank, but says another host for ranks in `elsewhere`.
class OtherHostComm final : public Communicator {
 public:
  OtherHostComm(Communicator& c, bool elsewhere) : c_(c), elsewhere_(elsewhere) {}
  int rank() const override { return c_.rank(); }
  int size() const override { return c_.size(); }
  void barrier() override { c_.barrier(); }
  void broadcast(std::vector<uint8_t>& b, int root) override {
    ++broadcasts;
    c_.broadcast(b, root);
  }
  void broadcast_without_spinning(std::vector<uint8_t>& b, int root, int us) override {
    c_.broadcast_without_spinning(b, root, us);
  }
  void gatherv(const void* d, size_t n, int root, std::vector<uint8_t>& r, std::vector<size_t>& c) override {
    c_.gatherv(d, n, root, r, c);
  }
  void alltoallv(const void* s, const std::vector<size_t>& sc, std::vector<uint8_t>& r,
                 std::vector<size_t>& rc) override {
    c_.alltoallv(s, sc, r, rc);
  }
  void send(const void* d, size_t n, int dst, int tag) override { c_.send(d, n, dst, tag); }
  void recv(std::vector<uint8_t>& out, int src, int tag) override { c_.recv(out, src, tag); }
  void sendrecv(const void* d, size_t n, int dst, int st, std::vector<uint8_t>& out, int src, int rt) override {
    c_.sendrecv(d, n, dst, st, out, src, rt);
  }
  void allreduce(double* v, int n, ReduceOp op) override { c_.allreduce(v, n, op); }
  void allreduce(int64_t* v, int n, ReduceOp op) override { c_.allreduce(v, n, op); }
  std::unique_ptr<Communicator> split(int color, int key) override { return c_.split(color, key); }
  std::string host_name() const override { return elsewhere_ ? "another-host" : c_.host_name(); }
  int broadcasts = 0;  // plain broadcasts through the communicator

 private:
  Communicator& c_;
  bool elsewhere_;
};

// Many broadcasts, some larger than the slot, some empty, some after an early wake-up: every rank gets
// each one intact and in order; only the larger ones go through the communicator's broadcast.
TEST(SharedBroadcast, HeadersArriveIntactInOrderWithMpiForWhatDoesNotFit) {
  constexpr int kBroadcasts = 400;
  constexpr size_t kSlot = 4096;
  int too_big = 0;
  for (int n = 1; n <= kBroadcasts; ++n) too_big += batch_of(n).size() > kSlot;
  ASSERT_GT(too_big, 10);
  for (int P : {2, 3, 5}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    run_loopback(P, [&](Communicator& loop) {
      OtherHostComm comm(loop, false);
      std::unique_ptr<WakeSignal> wake = make_futex_wake_signal(comm, 0);
      ASSERT_TRUE(wake);
      SharedBroadcast bcast(comm, IdleWait{wake.get(), 500}, kSlot);
      EXPECT_TRUE(bcast.shared());
      const int before = comm.broadcasts;
      for (int n = 1; n <= kBroadcasts; ++n) {
        std::vector<uint8_t> b;
        if (comm.rank() == 0) {
          b = batch_of(n);
          if (n % 3 == 0) wake->wake_early();  // as swpool's socket thread does when a request arrives
        } else {
          b.assign(17, 0xEE);  // stale bytes the broadcast must replace
        }
        bcast.broadcast(b);
        ASSERT_EQ(b, batch_of(n)) << "rank " << comm.rank() << " broadcast " << n;
        if (n % 50 == 0) comm.barrier();  // now and then all in step, mostly not
      }
      EXPECT_EQ(comm.broadcasts - before, too_big) << "rank " << comm.rank();
      EXPECT_EQ(bcast.by_mpi(), static_cast<uint64_t>(too_big));
    });
  }
}

// A rank on another host (its host name differs): no slot for anyone, every broadcast through MPI, intact.
TEST(SharedBroadcast, ARankOnAnotherHostKeepsEveryBroadcastOnMpi) {
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    run_loopback(P, [&](Communicator& loop) {
      OtherHostComm comm(loop, loop.rank() == P - 1);
      // The futex signal needs one host: the communicator's polling wait stands in (as in swpool).
      SharedBroadcast bcast(comm, IdleWait{nullptr, 200}, 4096);
      EXPECT_FALSE(bcast.shared());
      for (int n = 1; n <= 60; ++n) {
        std::vector<uint8_t> b = comm.rank() == 0 ? batch_of(n) : std::vector<uint8_t>(3, 1);
        bcast.broadcast(b);
        ASSERT_EQ(b, batch_of(n)) << "rank " << comm.rank() << " broadcast " << n;
      }
      EXPECT_EQ(bcast.by_mpi(), 60u);
    });
    // With a wake signal on every rank too: still not shared when one rank is elsewhere.
    run_loopback(P, [&](Communicator& loop) {
      OtherHostComm comm(loop, loop.rank() == P - 1);
      std::unique_ptr<WakeSignal> wake = make_futex_wake_signal(loop, 0);  // the host check stays with comm
      SharedBroadcast bcast(comm, IdleWait{wake.get(), 200}, 4096);
      EXPECT_FALSE(bcast.shared());
      for (int n = 1; n <= 30; ++n) {
        std::vector<uint8_t> b = comm.rank() == 0 ? batch_of(n) : std::vector<uint8_t>();
        bcast.broadcast(b);
        ASSERT_EQ(b, batch_of(n));
      }
    });
  }
}

// Rank 0 writes and goes on: a reader 200 ms late does not hold it up, unless rank 0 is a whole
// broadcast ahead (the slot still holds the unread one): then it waits, asleep, until the reader took it.
TEST(SharedBroadcast, RankZeroDoesNotWaitForASlowReaderUnlessAWholeBroadcastAhead) {
  constexpr auto kLate = 200ms;
  run_loopback(2, [&](Communicator& comm) {
    std::unique_ptr<WakeSignal> wake = make_futex_wake_signal(comm, 0);
    SharedBroadcast bcast(comm, IdleWait{wake.get(), 500}, 4096);
    ASSERT_TRUE(bcast.shared());
    std::vector<uint8_t> b;
    if (comm.rank() == 0) {
      b = batch_of(1);
      auto t = Clock::now();
      bcast.broadcast(b);
      const double first_ms = ms_since(t);
      EXPECT_LT(first_ms, 50.0) << "rank 0 waited for the reader";
      EXPECT_EQ(bcast.root_waits(), 0u);
      b = batch_of(2);
      t = Clock::now();
      const double cpu = thread_cpu_ms();
      bcast.broadcast(b);  // rank 1 has not read the first yet
      const double second_ms = ms_since(t);
      EXPECT_GT(second_ms, 100.0) << "rank 0 overwrote a broadcast not yet read";
      EXPECT_LT(thread_cpu_ms() - cpu, 30.0) << "rank 0 spun while it waited";
      EXPECT_EQ(bcast.root_waits(), 1u);
      // In step (a reply from rank 1 after each broadcast, as a batch's): rank 0 never waits.
      for (int n = 3; n < 103; ++n) {
        std::vector<uint8_t> reply;
        comm.recv(reply, 1, 7);  // rank 1's reply to broadcast n - 1
        ASSERT_EQ(reply.size(), 1u);
        b = batch_of(n);
        bcast.broadcast(b);
      }
      EXPECT_EQ(bcast.root_waits(), 1u);
    } else {
      std::this_thread::sleep_for(kLate);
      for (int n = 1; n < 103; ++n) {
        bcast.broadcast(b);
        ASSERT_EQ(b, batch_of(n)) << "broadcast " << n;
        if (n >= 2 && n < 102) {
          const uint8_t one = 1;
          comm.send(&one, 1, 0, 7);
        }
      }
    }
  });
}

// Ranks waiting 300 ms for a broadcast sleep (the futex signal without spin), and wake when it comes.
TEST(SharedBroadcast, IdleRanksSleepAndWakeForTheBroadcast) {
  constexpr auto kIdle = 300ms;
  constexpr double kIdleCpuMs = 30.0;  // spinning would use ~300
  run_loopback(3, [&](Communicator& comm) {
    std::unique_ptr<WakeSignal> wake = make_futex_wake_signal(comm, 0);
    SharedBroadcast bcast(comm, IdleWait{wake.get(), 500}, 4096);
    ASSERT_TRUE(bcast.shared());
    comm.barrier();
    std::vector<uint8_t> b;
    if (comm.rank() == 0) {
      std::this_thread::sleep_for(kIdle);
      b = batch_of(5);
      bcast.broadcast(b);
    } else {
      const double cpu = thread_cpu_ms();
      const auto t = Clock::now();
      bcast.broadcast(b);
      EXPECT_GE(ms_since(t), 250.0);
      EXPECT_LT(thread_cpu_ms() - cpu, kIdleCpuMs) << "rank " << comm.rank() << " used CPU while idle";
      EXPECT_EQ(b, batch_of(5));
    }
  });
}

}  // namespace
}  // namespace sw
