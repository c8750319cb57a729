// futex_wake_signal_test.cpp: the shared-memory wake-up on loopback ranks: every wake reaches
// every waiter once, in order; a waiting rank sleeps; nothing is left in /dev/shm.
#include "pool/futex_wake_signal.h"

#include <gtest/gtest.h>

#include <chrono>
#include <ctime>
#include <filesystem>
#include <future>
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
  FutexWakeSignal root(counter, root_page, 0);
  root.wake();  // before the waiter exists
  void* waiter_page = page();  // the waiter's own mapping, unmapped by its destructor; its word is unused
  FutexWakeSignal waiter(counter, waiter_page, 0);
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

// An early wake-up (swpool's socket thread, as a request arrives) is the next broadcast's
// wake-up: the waiter wakes at once, the broadcast's wake() raises nothing more, and a second
// early call before it is no second wake-up. The shared counter says how many were raised.
TEST(FutexWakeSignal, AnEarlyWakeUpIsTheNextBroadcastsOnlyOne) {
  void* root_page = ::mmap(nullptr, sizeof(uint32_t), PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
  void* waiter_page = ::mmap(nullptr, sizeof(uint32_t), PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
  ASSERT_NE(root_page, MAP_FAILED);
  ASSERT_NE(waiter_page, MAP_FAILED);
  auto* counter = static_cast<uint32_t*>(root_page);
  FutexWakeSignal root(counter, root_page, 0);
  FutexWakeSignal waiter(counter, waiter_page, 0);
  auto returns_within = [&](std::chrono::milliseconds limit) {
    auto waited = std::async(std::launch::async, [&] { waiter.wait(); });
    if (waited.wait_for(limit) == std::future_status::ready) return true;
    root.wake_early();  // release it so the test ends (and take that wake-up back)
    root.wake();
    waited.wait();
    return false;
  };
  EXPECT_FALSE(root.woken_early());
  std::thread([&] { root.wake_early(); }).join();  // another thread of rank 0
  EXPECT_TRUE(root.woken_early());
  root.wake_early();  // a second arrival before the broadcast
  EXPECT_EQ(*counter, 1u);
  EXPECT_TRUE(returns_within(std::chrono::seconds(2))) << "the early wake-up did not wake the waiter";
  root.wake();  // the broadcast it was for
  EXPECT_FALSE(root.woken_early());
  EXPECT_EQ(*counter, 1u) << "the broadcast's wake() raised a second wake-up";
  EXPECT_FALSE(returns_within(std::chrono::milliseconds(150))) << "the waiter woke without a new wake-up";
  root.wake();  // a broadcast without an early wake-up raises its own
  EXPECT_EQ(*counter, 3u);  // the release above took one, this one more
  EXPECT_TRUE(returns_within(std::chrono::seconds(2)));
}

}  // namespace
}  // namespace sw
