// shared_broadcast.cpp: the shared slot's set-up, rank 0's write and the others' read.
#include "pool/shared_broadcast.h"

#include "pool/shared_futex.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cstring>
#include <stdexcept>
#include <string>

namespace sw {

namespace {
constexpr size_t kLine = 64;  // one cache line per word another rank writes
}  // namespace

// The shared page: rank 0's line (the broadcast's sequence number, size, MPI flag), one line per
// rank with the sequence number it acknowledged, then the data.
struct SharedBroadcast::Page {
  uint32_t seq;     // the last broadcast rank 0 wrote (1, 2, ...; 0: none yet)
  uint32_t by_mpi;  // 1: it did not fit and follows through MPI
  uint64_t bytes;   // its size in the data
  uint32_t readers_waiting;  // ranks asleep on seq (woken by a signal that returned before the go)
  uint32_t* ack(int rank) { return reinterpret_cast<uint32_t*>(reinterpret_cast<unsigned char*>(this) + kLine * rank); }
  unsigned char* data(int ranks) { return reinterpret_cast<unsigned char*>(this) + kLine * ranks; }
};

SharedBroadcast::SharedBroadcast(Communicator& comm, const IdleWait& idle, size_t slot_bytes)
    : comm_(comm), idle_(idle), slot_bytes_(slot_bytes) {
  const int P = comm.size();
  if (P == 1) return;
  // Every rank must agree: a wake signal on each (sequencing the slot), and one host.
  if (comm.allreduce(int64_t(idle.wake != nullptr), ReduceOp::min) == 0 || !comm.same_host()) return;
  const bool root = comm.rank() == 0;
  page_bytes_ = kLine * static_cast<size_t>(P) + slot_bytes;  // line 0 is rank 0's (ack(0) unused)
  // A name no other pool or test uses: rank 0's pid and this object.
  std::string name = root ? "/sw-bcast-" + std::to_string(::getpid()) + "-" +
                                std::to_string(reinterpret_cast<uintptr_t>(this))
                          : std::string();
  std::vector<uint8_t> wire(name.begin(), name.end());
  comm.broadcast(wire, 0);
  name.assign(wire.begin(), wire.end());
  int fd = -1;
  if (root) {
    fd = ::shm_open(name.c_str(), O_CREAT | O_EXCL | O_RDWR, 0600);
    if (fd >= 0 && ::ftruncate(fd, static_cast<off_t>(page_bytes_)) != 0) {
      ::close(fd);
      fd = -1;
    }
  }
  comm.barrier();  // the object exists (or not) before the others open it
  if (!root) fd = ::shm_open(name.c_str(), O_RDWR, 0600);
  void* page = fd >= 0 ? ::mmap(nullptr, page_bytes_, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0) : MAP_FAILED;
  if (fd >= 0) ::close(fd);
  const int64_t failed = comm.allreduce(int64_t(page == MAP_FAILED), ReduceOp::max);
  if (root && (fd >= 0 || page != MAP_FAILED)) ::shm_unlink(name.c_str());  // every rank mapped it, or gave up
  comm.barrier();  // gone from the file system before any rank returns
  if (failed) {
    if (page != MAP_FAILED) ::munmap(page, page_bytes_);
    return;  // MPI for every broadcast
  }
  page_ = static_cast<Page*>(page);  // a fresh page is zero: seq 0, every ack 0
}

SharedBroadcast::~SharedBroadcast() {
  if (page_) ::munmap(page_, page_bytes_);
}

void SharedBroadcast::broadcast(std::vector<uint8_t>& bytes) {
  if (!page_) {
    ++by_mpi_;
    comm_.broadcast_idle(bytes, 0, idle_);
    return;
  }
  const int P = comm_.size(), me = comm_.rank();
  const uint32_t seq = ++seq_;
  if (me == 0) {
    // The slot is free once every rank acknowledged the last broadcast (seq - 1).
    bool waited = false;
    for (int q = 1; q < P; ++q) {
      uint32_t* ack = page_->ack(q);
      for (uint32_t a; (a = __atomic_load_n(ack, __ATOMIC_ACQUIRE)) != seq - 1;) {
        waited = true;
        futex_wait(ack, a);
      }
    }
    root_waits_ += waited;
    const bool fits = bytes.size() <= slot_bytes_;
    if (fits && !bytes.empty()) std::memcpy(page_->data(P), bytes.data(), bytes.size());
    page_->bytes = fits ? bytes.size() : 0;
    page_->by_mpi = fits ? 0 : 1;
    __atomic_store_n(&page_->seq, seq, __ATOMIC_SEQ_CST);
    if (__atomic_load_n(&page_->readers_waiting, __ATOMIC_SEQ_CST) != 0) futex_wake_all(&page_->seq);
    idle_.wake->wake();  // the go: the slot is written before it
    if (!fits) {
      ++by_mpi_;
      comm_.broadcast(bytes, 0);  // every rank is awake in it (broadcast_idle's second half)
    }
    return;
  }
  idle_.wake->wait();
  uint32_t written = __atomic_load_n(&page_->seq, __ATOMIC_ACQUIRE);
  // FutexWakeSignal returns at the go, after the write; a signal that returns at an early
  // wake-up (comm/idle_wait.h) leaves this rank to wait here for the write, asleep.
  while (written == seq - 1) {
    __atomic_fetch_add(&page_->readers_waiting, 1, __ATOMIC_SEQ_CST);
    if ((written = __atomic_load_n(&page_->seq, __ATOMIC_SEQ_CST)) == seq - 1) futex_wait(&page_->seq, written);
    __atomic_fetch_sub(&page_->readers_waiting, 1, __ATOMIC_SEQ_CST);
    written = __atomic_load_n(&page_->seq, __ATOMIC_ACQUIRE);
  }
  if (written != seq)  // rank 0 writes seq only once seq - 1 was acknowledged
    throw std::logic_error("shared broadcast: waiting for broadcast " + std::to_string(seq) + ", slot holds " +
                           std::to_string(written));
  const bool mpi = page_->by_mpi != 0;
  if (!mpi) bytes.assign(page_->data(P), page_->data(P) + page_->bytes);
  uint32_t* ack = page_->ack(me);
  __atomic_store_n(ack, seq, __ATOMIC_RELEASE);  // rank 0 may write the next one
  futex_wake_all(ack);
  if (mpi) {
    ++by_mpi_;
    comm_.broadcast(bytes, 0);
  }
}

}  // namespace sw
