// mpi_comm.cpp: the Communicator over MPI; the only file of the project that calls MPI.
#include "comm/mpi_comm.h"

#include <linux/futex.h>
#include <mpi.h>
#include <sys/prctl.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <cerrno>
#include <ctime>

#include <algorithm>
#include <chrono>
#include <climits>
#include <cstring>
#include <stdexcept>
#include <string>
#include <thread>

namespace sw {

namespace {

// Throws with MPI's own message when a call fails (the communicators use MPI_ERRORS_RETURN).
void check(int err, const char* what) {
  if (err == MPI_SUCCESS) return;
  char msg[MPI_MAX_ERROR_STRING];
  int len = 0;
  MPI_Error_string(err, msg, &len);
  throw std::runtime_error(std::string("MPI ") + what + " failed: " + std::string(msg, len));
}

MPI_Op mpi_op(ReduceOp op) {
  switch (op) {
    case ReduceOp::min: return MPI_MIN;
    case ReduceOp::max: return MPI_MAX;
    case ReduceOp::sum: return MPI_SUM;
  }
  return MPI_SUM;
}

constexpr int kTagLarge = 1;  // chunked collective fallbacks, on the internal communicator

// Every wait of this file: until `done()` (one MPI_Test or MPI_Improbe, which also drives Open MPI's
// progress) is true, testing back to back for kQuietSpinUs, then between sleeps that double from
// kQuietFirstSleepUs up to kQuietMaxSleepUs. Open MPI's own blocking waits poll (sched_yield with
// mpi_yield_when_idle, which still holds the core): perf of the pool at P = 2 on 2 cores put half of
// rank 0's CPU at one client, and an eighth at 8 clients, in waits for the other rank (the compositor's
// gatherv while the other rank renders, a batch's broadcast while it wakes), CPU the other rank, the
// server and the clients needed. A wait now costs at most about kQuietMaxSleepUs of latency past the
// peer's arrival, and a few microseconds of CPU per sleep.
constexpr int kQuietSpinUs = 30;
constexpr int kQuietFirstSleepUs = 10;
constexpr int kQuietMaxSleepUs = 80;
// With peer wake-ups (below), a wait that has lasted kQuietLongAfterUs sleeps up to kQuietLongSleepUs: its
// end comes with a peer's nudge, and each timed wake-up costs CPU (about 25 us of it per sleep on the KVM
// host of 2026-12-24: 2264 sleeps of 80 us in 250 ms used 51 ms; a rank waiting for a slow peer then burnt
// a quarter of a core the others needed).
constexpr int kQuietLongAfterUs = 1000;
constexpr int kQuietLongSleepUs = 320;

// Whether every rank of MPI_COMM_WORLD shares this rank's host (MpiComm::world() sets it once). The quiet
// waits are for ranks that share cores with each other and the server. Across hosts they cost latency:
// Open MPI's TCP transport is progressed by its event loop, which MPI_Test-based waits trip far less often
// than its own blocking waits do (MPI ping-pong over TCP, `bench/pingpong.cpp`, this host: 0-byte T_s
// 11-12 us with blocking waits, 145 us with the quiet ones). So across hosts every wait is MPI's own.
bool g_one_host = true;

// Peer wake-ups of the quiet waits (one host). A rank in the sleeping part of a quiet wait sleeps on a futex
// word of its own (its WakeSlot, in memory every rank of the host maps: an MPI shared-memory window) for at
// most the sleep it would have taken; a rank that has just posted or completed an operation (nudge_peers)
// bumps the word of every rank flagged asleep and wakes it. A wait so ends one futex wake-up after the
// operation that ends it, not up to a sleep after it, and a long wait can sleep longer (kQuietLongSleepUs),
// which costs it a third of the timed wake-ups. A step that a peer takes inside an MPI_Test of its own wait
// (a rendezvous's acknowledgement, a collective's next round) posts and completes nothing there, so it wakes
// no one: the timed sleep is the fallback, and correctness never depends on a wake-up. Measured against the
// sleeps alone (docs/parallel.md, 2026-12-24; two pools, frames interleaved): pool time per frame within 2%
// at P = 2 and 5% at P = 4; a 250 ms wait's CPU 52-64 -> 22-25 ms; loopback-TCP ping-pong 132.7 -> 6.9 us.
struct alignas(64) WakeSlot {
  uint32_t seq;       // bumped by each nudge while the rank sleeps (the futex word)
  uint32_t sleeping;  // 1 while the rank is in the sleeping part of a quiet wait
};
WakeSlot* g_slots = nullptr;  // one per rank of MPI_COMM_WORLD (every rank is on this host), or null
int g_slot_count = 0;
int g_my_slot = -1;
MPI_Win g_slots_window = MPI_WIN_NULL;
uint64_t g_woken_by_peer = 0;  // sleeps a nudge ended (MpiComm::wakes_by_peers)

// Wakes every other rank of the host asleep in a quiet wait (what this rank just posted or completed may be
// what it waits for). A rank that sleeps is flagged before it tests its request; the fence orders this
// rank's MPI stores before its read of the flag, so either the sleeper's test sees them or the sleeper is
// woken.
void nudge_peers() {
  if (!g_slots) return;
  __atomic_thread_fence(__ATOMIC_SEQ_CST);
  for (int r = 0; r < g_slot_count; ++r) {
    if (r == g_my_slot || !__atomic_load_n(&g_slots[r].sleeping, __ATOMIC_RELAXED)) continue;
    __atomic_fetch_add(&g_slots[r].seq, 1u, __ATOMIC_RELEASE);
    ::syscall(SYS_futex, &g_slots[r].seq, FUTEX_WAKE, 1, nullptr, nullptr, 0);
  }
}

// Sleeps `us` microseconds, or until a peer's nudge moves this rank's word from `seen` (which the caller read
// before it last tested its request).
void sleep_or_nudge(int us, uint32_t seen) {
  if (!g_slots) return std::this_thread::sleep_for(std::chrono::microseconds(us));
  const timespec limit{0, long(us) * 1000};
  const long r = ::syscall(SYS_futex, &g_slots[g_my_slot].seq, FUTEX_WAIT, seen, &limit, nullptr, 0);
  if (r == 0 || errno == EAGAIN) ++g_woken_by_peer;
}

template <class Done>
void quietly(Done done) {
  if (done()) return;
  using Clock = std::chrono::steady_clock;
  const Clock::time_point spin_until = Clock::now() + std::chrono::microseconds(kQuietSpinUs);
  while (Clock::now() < spin_until)
    if (done()) return;
  // The kernel's default timer slack (50 us) would stretch every short sleep: 1 us for this thread.
  thread_local const bool slack = ::prctl(PR_SET_TIMERSLACK, 1000UL, 0, 0, 0) == 0;
  (void)slack;
  // Flagged asleep for the sleeping part, and unflagged however it ends (a done() that throws too: a flag
  // left up would draw a futex wake-up from every peer operation from then on).
  struct Asleep {
    WakeSlot* const slot;  // this rank's, or null without wake slots
    explicit Asleep(WakeSlot* s) : slot(s) { if (slot) __atomic_store_n(&slot->sleeping, 1u, __ATOMIC_SEQ_CST); }
    ~Asleep() { if (slot) __atomic_store_n(&slot->sleeping, 0u, __ATOMIC_RELAXED); }
  } asleep(g_slots ? &g_slots[g_my_slot] : nullptr);
  const Clock::time_point long_from = spin_until + std::chrono::microseconds(kQuietLongAfterUs);
  for (int us = kQuietFirstSleepUs;;) {
    // The word is read before the test: a nudge after the test moves it, and the futex then does not sleep.
    const uint32_t seen = asleep.slot ? __atomic_load_n(&asleep.slot->seq, __ATOMIC_ACQUIRE) : 0;
    if (done()) return;
    sleep_or_nudge(us, seen);
    const int cap = asleep.slot && Clock::now() > long_from ? kQuietLongSleepUs : kQuietMaxSleepUs;
    us = std::min(2 * us, cap);
  }
}

// The wake slots in a window of shared memory over the host's ranks (rank 0 of `node` holds it, zeroed);
// without them (the window could not be made on some rank) the quiet waits only sleep.
void map_wake_slots(MPI_Comm node) {
  int rank = 0, size = 1;
  check(MPI_Comm_rank(node, &rank), "Comm_rank");
  check(MPI_Comm_size(node, &size), "Comm_size");
  check(MPI_Comm_set_errhandler(node, MPI_ERRORS_RETURN), "Comm_set_errhandler");
  void* mine = nullptr;
  MPI_Win window = MPI_WIN_NULL;
  const MPI_Aint bytes = rank == 0 ? MPI_Aint(sizeof(WakeSlot)) * size : 0;
  int ok = MPI_Win_allocate_shared(bytes, 1, MPI_INFO_NULL, node, &mine, &window) == MPI_SUCCESS;
  void* slots = nullptr;
  if (ok) {
    MPI_Aint at_root = 0;
    int unit = 0;
    ok = MPI_Win_shared_query(window, 0, &at_root, &unit, &slots) == MPI_SUCCESS &&
         at_root >= MPI_Aint(sizeof(WakeSlot)) * size;
  }
  if (ok && rank == 0) std::memset(slots, 0, sizeof(WakeSlot) * size);
  check(MPI_Allreduce(MPI_IN_PLACE, &ok, 1, MPI_INT, MPI_MIN, node), "Allreduce");  // also: zeroed before use
  if (!ok) return;
  g_slots = static_cast<WakeSlot*>(slots);
  g_slot_count = size;
  g_my_slot = rank;
  g_slots_window = window;
}

// MPI_Wait, quietly on one host.
void wait(MPI_Request* request, const char* what) {
  if (!g_one_host) return check(MPI_Wait(request, MPI_STATUS_IGNORE), what);
  nudge_peers();  // the operation just posted
  quietly([&] {
    int finished = 0;
    check(MPI_Test(request, &finished, MPI_STATUS_IGNORE), what);
    return finished != 0;
  });
  nudge_peers();  // its completion (this rank's part of it may be what a peer waits for)
}

}  // namespace

// MpiComm::Impl Definition
struct MpiComm::Impl {
  MPI_Comm comm = MPI_COMM_NULL;      // user traffic and collectives
  MPI_Comm internal = MPI_COMM_NULL;  // point-to-point fallbacks of the collectives (never meets user tags)
  int rank = 0, size = 1;             // this rank, ranks
  std::vector<uint64_t> u64;          // exchanged counts, reused
  std::vector<uint64_t> u64_send;     // alltoallv's send counts, reused
  std::vector<size_t> s_off, r_off;   // alltoallv fallback block offsets, reused
  std::vector<int> icount, idispl;    // MPI int counts and displacements, reused
  std::vector<int> icount2, idispl2;  // the receive side of alltoallv
  std::vector<MPI_Request> requests;  // outstanding chunk sends
  std::vector<uint8_t> scratch;       // staging of the fallbacks
  size_t chunk = kMpiChunkBytes;      // largest single message (bytes)

  // Largest collective count before the point-to-point fallback.
  uint64_t collective_limit() const { return std::min<uint64_t>(chunk, uint64_t(INT_MAX)); }

  // Takes ownership of `c` (already a private duplicate).
  explicit Impl(MPI_Comm c) : comm(c) {
    check(MPI_Comm_set_errhandler(comm, MPI_ERRORS_RETURN), "Comm_set_errhandler");
    check(MPI_Comm_dup(comm, &internal), "Comm_dup");
    check(MPI_Comm_rank(comm, &rank), "Comm_rank");
    check(MPI_Comm_size(comm, &size), "Comm_size");
  }
  ~Impl() {
    int finalized = 0;
    MPI_Finalized(&finalized);
    if (finalized) return;  // too late to free: MPI_Finalize released them
    if (internal != MPI_COMM_NULL) MPI_Comm_free(&internal);
    if (comm != MPI_COMM_NULL) MPI_Comm_free(&comm);
  }

  // Sends n bytes as chunks of at most `chunk` bytes; the last chunk is shorter (possibly empty).
  void send_chunks(const void* data, size_t n, int dst, int tag, MPI_Comm c) {
    const uint8_t* p = static_cast<const uint8_t*>(data);
    size_t off = 0;  // bytes sent so far
    while (true) {
      const size_t len = std::min(n - off, chunk);
      MPI_Request sent;
      check(MPI_Isend(p + off, static_cast<int>(len), MPI_BYTE, dst, tag, c, &sent), "Isend");
      wait(&sent, "Send");
      off += len;
      if (len < chunk) break;
    }
  }
  // Nonblocking variant: requests are appended to `requests`.
  void isend_chunks(const void* data, size_t n, int dst, int tag, MPI_Comm c) {
    const uint8_t* p = static_cast<const uint8_t*>(data);
    size_t off = 0;  // bytes posted so far
    while (true) {
      const size_t len = std::min(n - off, chunk);
      requests.emplace_back();
      check(MPI_Isend(p + off, static_cast<int>(len), MPI_BYTE, dst, tag, c, &requests.back()), "Isend");
      off += len;
      if (len < chunk) break;
    }
  }
  void wait_all() {
    if (requests.empty()) return;
    for (MPI_Request& r : requests) wait(&r, "Waitall");
    requests.clear();
  }
  // The root's n bytes (its size already broadcast) into every rank's `bytes`, in chunks.
  void broadcast_payload(std::vector<uint8_t>& bytes, uint64_t n, int root) {
    if (rank != root) bytes.resize(n);
    for (size_t off = 0; off < n; off += chunk) {
      const size_t len = std::min(size_t(n) - off, chunk);
      MPI_Request done;
      check(MPI_Ibcast(bytes.data() + off, static_cast<int>(len), MPI_BYTE, root, comm, &done), "Ibcast");
      wait(&done, "Bcast");
    }
  }
  // Receives one chunked message into `out` (resized), probing each chunk's size.
  void recv_chunks(std::vector<uint8_t>& out, int src, int tag, MPI_Comm c) {
    out.clear();
    while (true) {
      MPI_Message msg;
      MPI_Status st;
      if (!g_one_host) {
        check(MPI_Mprobe(src, tag, c, &msg, &st), "Mprobe");
      } else {
        quietly([&] {
          int found = 0;
          check(MPI_Improbe(src, tag, c, &found, &msg, &st), "Improbe");
          return found != 0;
        });
      }
      int len = 0;
      check(MPI_Get_count(&st, MPI_BYTE, &len), "Get_count");
      const size_t at = out.size();
      out.resize(at + size_t(len));
      MPI_Request received;
      check(MPI_Imrecv(out.data() + at, len, MPI_BYTE, &msg, &received), "Imrecv");
      wait(&received, "Mrecv");
      if (size_t(len) < chunk) break;
    }
  }
};

MpiSession::MpiSession(int* argc, char*** argv) {
  int initialized = 0;
  MPI_Initialized(&initialized);
  if (initialized) return;
  int provided = 0;
  check(MPI_Init_thread(argc, argv, MPI_THREAD_FUNNELED, &provided), "Init_thread");
}

MpiSession::~MpiSession() {
  int finalized = 0;
  MPI_Finalized(&finalized);
  if (finalized) return;
  if (g_slots_window != MPI_WIN_NULL) {  // collective over the host's ranks, as the Finalize after it
    g_slots = nullptr;
    MPI_Win_free(&g_slots_window);
  }
  MPI_Finalize();
}

MpiComm::MpiComm(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
MpiComm::~MpiComm() = default;

std::unique_ptr<MpiComm> MpiComm::world() {
  MPI_Comm node;  // the ranks that share this rank's memory (its host)
  check(MPI_Comm_split_type(MPI_COMM_WORLD, MPI_COMM_TYPE_SHARED, 0, MPI_INFO_NULL, &node), "Comm_split_type");
  int on_host = 0, in_world = 0;
  check(MPI_Comm_size(node, &on_host), "Comm_size");
  check(MPI_Comm_size(MPI_COMM_WORLD, &in_world), "Comm_size");
  // Every rank knows: a rank alone on its host would otherwise wait quietly for ranks that wait loudly.
  int one_host = on_host == in_world ? 1 : 0;
  check(MPI_Allreduce(MPI_IN_PLACE, &one_host, 1, MPI_INT, MPI_MIN, MPI_COMM_WORLD), "Allreduce");
  g_one_host = one_host != 0;
  if (g_one_host && in_world > 1 && !g_slots) map_wake_slots(node);
  MPI_Comm_free(&node);
  MPI_Comm c;
  check(MPI_Comm_dup(MPI_COMM_WORLD, &c), "Comm_dup");
  return std::unique_ptr<MpiComm>(new MpiComm(std::make_unique<Impl>(c)));
}

std::unique_ptr<MpiComm> MpiComm::duplicate(const void* mpi_comm) {
  MPI_Comm c;
  check(MPI_Comm_dup(*static_cast<const MPI_Comm*>(mpi_comm), &c), "Comm_dup");
  return std::unique_ptr<MpiComm>(new MpiComm(std::make_unique<Impl>(c)));
}

uint64_t MpiComm::wakes_by_peers() { return g_woken_by_peer; }

void MpiComm::set_message_limit(size_t bytes) { impl_->chunk = std::max<size_t>(bytes, 1); }

int MpiComm::rank() const { return impl_->rank; }
int MpiComm::size() const { return impl_->size; }

void MpiComm::barrier() {
  MPI_Request done;
  check(MPI_Ibarrier(impl_->comm, &done), "Ibarrier");
  wait(&done, "Barrier");
}

void MpiComm::broadcast(std::vector<uint8_t>& bytes, int root) {
  Impl& m = *impl_;
  if (m.size == 1) return;
  uint64_t n = bytes.size();  // the root's size
  MPI_Request size_sent;
  check(MPI_Ibcast(&n, 1, MPI_UINT64_T, root, m.comm, &size_sent), "Ibcast");
  wait(&size_sent, "Bcast");
  m.broadcast_payload(bytes, n, root);
  if (m.rank == root) bytes_sent_ += n * uint64_t(m.size - 1);
}

void MpiComm::broadcast_without_spinning(std::vector<uint8_t>& bytes, int root, int poll_us) {
  Impl& m = *impl_;
  if (m.size == 1) return;
  // Only the size waits (the root may be idle for long); a short sleep between
  // tests keeps an idle rank at a few percent of a core. The payload follows
  // at once, so its blocking broadcast spins for microseconds only.
  uint64_t n = bytes.size();  // the root's size
  MPI_Request size_sent;
  check(MPI_Ibcast(&n, 1, MPI_UINT64_T, root, m.comm, &size_sent), "Ibcast");
  for (int done = 0;;) {
    check(MPI_Test(&size_sent, &done, MPI_STATUS_IGNORE), "Test");
    if (done) break;
    std::this_thread::sleep_for(std::chrono::microseconds(poll_us));
  }
  m.broadcast_payload(bytes, n, root);
  if (m.rank == root) bytes_sent_ += n * uint64_t(m.size - 1);
}

void MpiComm::gatherv(const void* data, size_t n, int root, std::vector<uint8_t>& recv, std::vector<size_t>& counts) {
  Impl& m = *impl_;
  recv.clear();
  counts.clear();
  // Every rank learns every count, so all agree on the path below.
  uint64_t mine = n;
  m.u64.resize(m.size);
  MPI_Request done;
  check(MPI_Iallgather(&mine, 1, MPI_UINT64_T, m.u64.data(), 1, MPI_UINT64_T, m.comm, &done), "Iallgather");
  wait(&done, "Allgather");
  uint64_t total = 0;  // bytes arriving at the root
  for (uint64_t c : m.u64) total += c;
  if (m.rank == root) {
    counts.assign(m.u64.begin(), m.u64.end());
    recv.resize(total);
  } else {
    bytes_sent_ += n;
  }
  if (total <= m.collective_limit()) {
    if (m.rank == root) {
      m.icount.resize(m.size);
      m.idispl.resize(m.size);
      int at = 0;  // displacement of rank r's block
      for (int r = 0; r < m.size; ++r) {
        m.icount[r] = static_cast<int>(m.u64[r]);
        m.idispl[r] = at;
        at += m.icount[r];
      }
    }
    check(MPI_Igatherv(data, static_cast<int>(n), MPI_BYTE, recv.data(), m.icount.data(), m.idispl.data(), MPI_BYTE,
                       root, m.comm, &done),
          "Igatherv");
    wait(&done, "Gatherv");
    return;
  }
  // Beyond the limit (2 GiB): every rank sends its block in chunks, the root receives them in rank order.
  if (m.rank != root) {
    m.send_chunks(data, n, root, kTagLarge, m.internal);
    return;
  }
  size_t at = 0;  // write position in recv
  for (int r = 0; r < m.size; ++r) {
    if (r == root) {
      if (n) std::memcpy(recv.data() + at, data, n);
    } else {
      m.recv_chunks(m.scratch, r, kTagLarge, m.internal);
      if (!m.scratch.empty()) std::memcpy(recv.data() + at, m.scratch.data(), m.scratch.size());
    }
    at += m.u64[r];
  }
}

void MpiComm::alltoallv(const void* send, const std::vector<size_t>& send_counts, std::vector<uint8_t>& recv,
                        std::vector<size_t>& recv_counts) {
  Impl& m = *impl_;
  if (int(send_counts.size()) != m.size) throw std::invalid_argument("MpiComm::alltoallv: one count per rank");
  std::vector<uint64_t>& sc = m.u64_send;  // send counts as uint64
  sc.assign(send_counts.begin(), send_counts.end());
  m.u64.resize(m.size);
  MPI_Request done;
  check(MPI_Ialltoall(sc.data(), 1, MPI_UINT64_T, m.u64.data(), 1, MPI_UINT64_T, m.comm, &done), "Ialltoall");
  wait(&done, "Alltoall");
  recv_counts.assign(m.u64.begin(), m.u64.end());
  uint64_t send_total = 0, recv_total = 0;
  for (int r = 0; r < m.size; ++r) {
    send_total += sc[r];
    recv_total += m.u64[r];
    if (r != m.rank) bytes_sent_ += sc[r];
  }
  recv.resize(recv_total);
  // All ranks must take the same path: any rank beyond int counts sends everyone to the fallback.
  int large = send_total > m.collective_limit() || recv_total > m.collective_limit();
  check(MPI_Iallreduce(MPI_IN_PLACE, &large, 1, MPI_INT, MPI_MAX, m.comm, &done), "Iallreduce");
  wait(&done, "Allreduce");
  const uint8_t* sp = static_cast<const uint8_t*>(send);
  if (!large) {
    m.icount.resize(m.size);
    m.idispl.resize(m.size);
    m.icount2.resize(m.size);
    m.idispl2.resize(m.size);
    int s_at = 0, r_at = 0;  // displacements
    for (int r = 0; r < m.size; ++r) {
      m.icount[r] = static_cast<int>(sc[r]);
      m.idispl[r] = s_at;
      s_at += m.icount[r];
      m.icount2[r] = static_cast<int>(m.u64[r]);
      m.idispl2[r] = r_at;
      r_at += m.icount2[r];
    }
    check(MPI_Ialltoallv(sp, m.icount.data(), m.idispl.data(), MPI_BYTE, recv.data(), m.icount2.data(),
                         m.idispl2.data(), MPI_BYTE, m.comm, &done),
          "Ialltoallv");
    wait(&done, "Alltoallv");
    return;
  }
  // Beyond the limit (2 GiB): pairwise exchanges (step s: send to rank+s, receive from rank-s), chunked.
  std::vector<size_t>& s_off = m.s_off;  // block offsets
  std::vector<size_t>& r_off = m.r_off;
  s_off.assign(m.size + 1, 0);
  r_off.assign(m.size + 1, 0);
  for (int r = 0; r < m.size; ++r) {
    s_off[r + 1] = s_off[r] + sc[r];
    r_off[r + 1] = r_off[r] + m.u64[r];
  }
  for (int s = 0; s < m.size; ++s) {
    const int dst = (m.rank + s) % m.size, src = (m.rank - s + m.size) % m.size;
    if (s == 0) {
      if (sc[m.rank]) std::memcpy(recv.data() + r_off[m.rank], sp + s_off[m.rank], sc[m.rank]);
      continue;
    }
    m.isend_chunks(sp + s_off[dst], sc[dst], dst, kTagLarge, m.internal);
    m.recv_chunks(m.scratch, src, kTagLarge, m.internal);
    m.wait_all();
    if (!m.scratch.empty()) std::memcpy(recv.data() + r_off[src], m.scratch.data(), m.scratch.size());
  }
}

void MpiComm::send(const void* data, size_t n, int dst, int tag) {
  if (tag < 0 || tag > kMaxUserTag) throw std::invalid_argument("MpiComm::send: tag out of range");
  impl_->send_chunks(data, n, dst, tag, impl_->comm);
  if (dst != impl_->rank) bytes_sent_ += n;
}

void MpiComm::recv(std::vector<uint8_t>& out, int src, int tag) {
  if (tag < 0 || tag > kMaxUserTag) throw std::invalid_argument("MpiComm::recv: tag out of range");
  impl_->recv_chunks(out, src, tag, impl_->comm);
}

void MpiComm::sendrecv(const void* data, size_t n, int dst, int send_tag, std::vector<uint8_t>& out, int src,
                       int recv_tag) {
  Impl& m = *impl_;
  if (send_tag < 0 || send_tag > kMaxUserTag || recv_tag < 0 || recv_tag > kMaxUserTag)
    throw std::invalid_argument("MpiComm::sendrecv: tag out of range");
  // The receive size is not known in advance: post the send, probe-receive, then complete the send.
  m.isend_chunks(data, n, dst, send_tag, m.comm);
  m.recv_chunks(out, src, recv_tag, m.comm);
  m.wait_all();
  if (dst != m.rank) bytes_sent_ += n;
}

void MpiComm::allreduce(double* values, int n, ReduceOp op) {
  if (impl_->size == 1 || n <= 0) return;
  MPI_Request done;
  check(MPI_Iallreduce(MPI_IN_PLACE, values, n, MPI_DOUBLE, mpi_op(op), impl_->comm, &done), "Iallreduce");
  wait(&done, "Allreduce");
  bytes_sent_ += sizeof(double) * uint64_t(n);
}

void MpiComm::allreduce(int64_t* values, int n, ReduceOp op) {
  if (impl_->size == 1 || n <= 0) return;
  MPI_Request done;
  check(MPI_Iallreduce(MPI_IN_PLACE, values, n, MPI_INT64_T, mpi_op(op), impl_->comm, &done), "Iallreduce");
  wait(&done, "Allreduce");
  bytes_sent_ += sizeof(int64_t) * uint64_t(n);
}

std::unique_ptr<Communicator> MpiComm::split(int color, int key) {
  MPI_Comm c = MPI_COMM_NULL;
  check(MPI_Comm_split(impl_->comm, color < 0 ? MPI_UNDEFINED : color, key, &c), "Comm_split");
  if (c == MPI_COMM_NULL) return nullptr;
  auto impl = std::make_unique<Impl>(c);
  impl->chunk = impl_->chunk;  // the sub-communicator keeps the message limit
  return std::unique_ptr<Communicator>(new MpiComm(std::move(impl)));
}

std::string MpiComm::host_name() const {
  char name[MPI_MAX_PROCESSOR_NAME] = {};
  int len = 0;
  check(MPI_Get_processor_name(name, &len), "Get_processor_name");
  return std::string(name, len);
}

}  // namespace sw
