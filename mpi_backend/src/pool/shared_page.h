// shared_page.h: one block of POSIX shared memory that every rank of a pool on one host maps (collective set-up).
//
// Rank 0 makes the object under a name of its own and tells the others; each maps it; once every
// rank has (or failed), the name is unlinked, so nothing outlives the processes that map it. A new
// object reads as zeros. Used for the idle ranks' wake-up counter (futex_wake_signal.cpp) and the
// claims of a frame-parallel batch (frame_batch.cpp).
#pragma once

#include <cstddef>
#include <string>

#include "comm/communicator.h"

namespace sw {

// SharedPage Definition: a mapping made by map_shared_page (move-only; unmapped when it goes).
class SharedPage {
 public:
  SharedPage() = default;
  SharedPage(void* data, size_t bytes) : data_(data), bytes_(bytes) {}
  SharedPage(SharedPage&& o) noexcept : data_(o.data_), bytes_(o.bytes_) { o.data_ = nullptr; }
  SharedPage& operator=(SharedPage&& o) noexcept;
  SharedPage(const SharedPage&) = delete;
  SharedPage& operator=(const SharedPage&) = delete;
  ~SharedPage();
  void* data() const { return data_; }
  // Gives the mapping up without unmapping it (for an owner that unmaps it itself).
  void* release();

 private:
  void* data_ = nullptr;
  size_t bytes_ = 0;
};

// Collective: `bytes` of shared memory under rank 0's `name` (a leading '/', unique on the host), mapped by
// every rank. Empty (data() null) on every rank when any rank could not map it; *error then says why on the
// ranks that failed (strerror of the failed call, or empty).
SharedPage map_shared_page(Communicator& comm, const std::string& name, size_t bytes, std::string* error = nullptr);

}  // namespace sw
