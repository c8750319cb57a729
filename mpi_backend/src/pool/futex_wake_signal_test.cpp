// futex_wake_signal_test.cpp: the shared-memory wake-up on loopback ranks: every wake reaches
// every waiter once, in order; a waiting rank sleeps; nothing is left in /dev/shm.
#include "pool/futex_wake_signal.h"

#include <gtest/gtest.h>

#include <chrono>
#include <ctime>
#include <filesystem>
#include <future>
#include <memory>
#include <stdexcept>
#include <thread>

#include <sys/mman.h>

#include "comm/loopback_comm.h"

namespace sw {
namespace {

double thread_cpu_s() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

int wake_files() {
  int n = 0;
  for (const auto& e : std::filesystem::directory_iterator("/dev/shm"))
    n += e.path().filename().string().rfind("shearwater-wake-", 0) == 0;
  return n;
}

// Rank 0's signal and a waiter's on one counter in one process (two threads stand for two
// ranks); each signal unmaps a page of its own, as each rank does in swpool.
struct TwoSignals {
  void* root_page = ::mmap(nullptr, sizeof(uint32_t), PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
  void* waiter_page = ::mmap(nullptr, sizeof(uint32_t), PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
  uint32_t* counter = static_cast<uint32_t*>(root_page);
  std::unique_ptr<FutexWakeSignal> root, waiter;
  TwoSignals() {
    if (root_page == MAP_FAILED || waiter_page == MAP_FAILED) throw std::runtime_error("mmap failed");
    root = std::make_unique<FutexWakeSignal>(counter, SharedPage(root_page, sizeof(uint32_t)), 0);
    waiter = std::make_unique<FutexWakeSignal>(counter, SharedPage(waiter_page, sizeof(uint32_t)), 0);
  }
};

TEST(FutexWakeSignal, EveryWakeReachesEveryRankOnceInOrderAndLeavesNoFile) {
  for (int P : {2, 3, 4}) {
    for (int spin_us : {0, 200}) {
      SCOPED_TRACE("P=" + std::to_string(P) + " spin_us=" + std::to_string(spin_us));
      const int before = wake_files();
      run_loopback(P, [&](Communicator& comm) {
        std::unique_ptr<WakeSignal> wake = make_futex_wake_signal(comm, spin_us);
        ASSERT_NE(wake, nullptr) << "loopback ranks share a host";
        EXPECT_EQ(wake_files(), before) << "the shared object's name is removed once every rank mapped it";
        for (uint8_t n = 0; n < 40; ++n) {
          if (comm.rank() == 0 && n % 8 == 0) std::this_thread::sleep_for(std::chrono::milliseconds(3));
          std::vector<uint8_t> bytes;
          if (comm.rank() == 0) bytes = {n, uint8_t(n * 3)};
          comm.broadcast_idle(bytes, 0, IdleWait{wake.get()});
          ASSERT_EQ(bytes, (std::vector<uint8_t>{n, uint8_t(n * 3)})) << "request " << int(n);
        }
      });
      EXPECT_EQ(wake_files(), before);
    }
  }
}

TEST(FutexWakeSignal, AWakeBeforeAWaiterIsMadeIsNotLost) {
  // Rank 0 may wake before another rank has built its signal over the shared page: the
  // waiter must still take that first wake-up as its own (CI once hung here).
  auto page = [] {
    void* p = ::mmap(nullptr, sizeof(uint32_t), PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
    EXPECT_NE(p, MAP_FAILED);
    return p;
  };
  void* root_page = page();
  auto* counter = static_cast<uint32_t*>(root_page);
  FutexWakeSignal root(counter, SharedPage(root_page, sizeof(uint32_t)), 0);
  root.wake();  // before the waiter exists
  void* waiter_page = page();  // the waiter's own mapping, unmapped by its destructor; its word is unused
  FutexWakeSignal waiter(counter, SharedPage(waiter_page, sizeof(uint32_t)), 0);
  auto waited = std::async(std::launch::async, [&] { waiter.wait(); });
  const bool returned = waited.wait_for(std::chrono::seconds(2)) == std::future_status::ready;
  if (!returned) {
    root.wake();  // release it so the test ends
    waited.wait();
  }
  EXPECT_TRUE(returned) << "the waiter missed the wake-up sent before it was constructed";
}

TEST(FutexWakeSignal, AnIdleRankSleeps) {
  run_loopback(3, [&](Communicator& comm) {
    std::unique_ptr<WakeSignal> wake = make_futex_wake_signal(comm, 100);
    std::vector<uint8_t> bytes = {7};
    const double cpu0 = thread_cpu_s();
    const auto t0 = std::chrono::steady_clock::now();
    if (comm.rank() == 0) std::this_thread::sleep_for(std::chrono::milliseconds(300));  // the pool is idle
    comm.broadcast_idle(bytes, 0, IdleWait{wake.get()});
    const double waited = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (comm.rank() != 0) {
      EXPECT_GE(waited, 0.25) << "a waiter returned before rank 0 woke it";
      EXPECT_LT(thread_cpu_s() - cpu0, 0.05) << "a waiting rank burned CPU for " << waited << " s";
    }
    EXPECT_EQ(bytes, std::vector<uint8_t>{7});
  });
}

// An early wake-up (swpool's socket thread, as a request arrives) gets the waiter ready; it
// returns at the broadcast's wake() (the go), not before, and a second early call before it is no
// second wake-up. The shared counter moves by two per broadcast, whichever way it was woken.
TEST(FutexWakeSignal, AnEarlyWakeUpReadiesTheWaiterForTheNextBroadcastsGo) {
  TwoSignals pair;
  uint32_t* counter = pair.counter;
  FutexWakeSignal& root = *pair.root;
  FutexWakeSignal& waiter = *pair.waiter;
  EXPECT_FALSE(root.woken_early());
  auto waited = std::async(std::launch::async, [&] { waiter.wait(); });
  std::this_thread::sleep_for(std::chrono::milliseconds(20));  // asleep on the futex
  std::thread([&] { root.wake_early(); }).join();  // another thread of rank 0
  root.wake_early();                               // a second arrival before the broadcast
  EXPECT_TRUE(root.woken_early());
  EXPECT_EQ(*counter, 1u);
  EXPECT_NE(waited.wait_for(std::chrono::milliseconds(100)), std::future_status::ready)
      << "the waiter returned on \"get ready\", before the broadcast's go";
  root.wake();  // the broadcast it was for
  EXPECT_FALSE(root.woken_early());
  EXPECT_EQ(*counter, 2u);
  ASSERT_EQ(waited.wait_for(std::chrono::seconds(2)), std::future_status::ready) << "the go did not wake the waiter";
  auto next = std::async(std::launch::async, [&] { waiter.wait(); });
  EXPECT_NE(next.wait_for(std::chrono::milliseconds(150)), std::future_status::ready)
      << "the waiter woke without a new wake-up";
  root.wake();  // a broadcast without an early wake-up: ready and go at once
  EXPECT_EQ(*counter, 4u);
  EXPECT_EQ(next.wait_for(std::chrono::seconds(2)), std::future_status::ready);
}

// A rank woken early whose go is late (rank 0 slow to screen, or busy elsewhere) spins only
// FutexWakeSignal::kReadySpinUs, then sleeps until the go.
TEST(FutexWakeSignal, AWaiterReadiedEarlySleepsWhenTheGoIsLate) {
  TwoSignals pair;
  FutexWakeSignal& root = *pair.root;
  FutexWakeSignal& waiter = *pair.waiter;
  double cpu = -1, waited_s = 0;
  std::thread t([&] {
    const auto t0 = std::chrono::steady_clock::now();
    const double c0 = thread_cpu_s();
    waiter.wait();
    cpu = thread_cpu_s() - c0;
    waited_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  root.wake_early();
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // the go is late
  root.wake();
  t.join();
  EXPECT_GE(waited_s, 0.3);
  EXPECT_LT(cpu, 0.05) << "a waiter readied early burned CPU while the go was late";
}

}  // namespace
}  // namespace sw
