// shared_futex.h: futex wait and wake on a 32-bit word in a page several processes map
// (shared, not process-private, futexes: the pool's wake-up counter, a batch's reply slots).
#pragma once

#include <linux/futex.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <climits>
#include <cstdint>

namespace sw {

// Sleeps while *word == expected (returns at once if it differs, or on a spurious wake-up: callers loop).
inline void futex_wait(uint32_t* word, uint32_t expected) {
  ::syscall(SYS_futex, word, FUTEX_WAIT, expected, nullptr, nullptr, 0);
}

// Wakes every process sleeping on `word`.
inline void futex_wake_all(uint32_t* word) { ::syscall(SYS_futex, word, FUTEX_WAKE, INT_MAX, nullptr, nullptr, 0); }

}  // namespace sw
