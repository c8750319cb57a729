// frame_batch.cpp: the batch's broadcast format and the replies' way to rank 0.
#include "pool/frame_batch.h"

#include "pool/shared_futex.h"
#include "pool/shared_page.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sched.h>
#include <unistd.h>

#include <atomic>
#include <climits>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <stdexcept>

namespace sw {

namespace {

constexpr int kTagReplyHeader = 32001;   // a batched frame's reply header, rank q -> 0
constexpr int kTagReplyPayload = 32002;  // its image
constexpr int kTagSlotName = 32003;      // rank 0 -> q: the shared slot's name and rank 0's host
constexpr int kTagSlotAck = 32004;       // q -> 0: 1 when q mapped the slot, 0 when not (another host)

void put_u32(std::vector<uint8_t>& out, uint32_t v) {
  const size_t at = out.size();
  out.resize(at + sizeof v);
  std::memcpy(out.data() + at, &v, sizeof v);
}

uint32_t get_u32(const std::vector<uint8_t>& in, size_t& at) {
  if (at + sizeof(uint32_t) > in.size()) throw std::runtime_error("frame batch: truncated broadcast");
  uint32_t v;
  std::memcpy(&v, in.data() + at, sizeof v);
  at += sizeof v;
  return v;
}


}  // namespace

void encode_batch(const std::deque<WaitingRequest>& waiting, size_t n, std::vector<uint8_t>& wire) {
  wire.clear();
  put_u32(wire, static_cast<uint32_t>(n));
  for (size_t q = 0; q < n; ++q) {
    const std::string& h = waiting[q].header;
    put_u32(wire, static_cast<uint32_t>(h.size()));
    wire.insert(wire.end(), h.begin(), h.end());
  }
}

std::vector<std::string> decode_batch(const std::vector<uint8_t>& wire) {
  size_t at = 0;
  std::vector<std::string> headers(get_u32(wire, at));
  for (std::string& h : headers) {
    const uint32_t len = get_u32(wire, at);
    if (at + len > wire.size()) throw std::runtime_error("frame batch: truncated broadcast");
    h.assign(reinterpret_cast<const char*>(wire.data() + at), len);
    at += len;
  }
  return headers;
}

void send_reply_to_root(Communicator& comm, const Reply& reply) {
  const std::string h = reply.header.dump();
  comm.send(h.data(), h.size(), 0, kTagReplyHeader);
  comm.send(reply.payload.data(), reply.payload.size(), 0, kTagReplyPayload);
}

Reply receive_reply_from(Communicator& comm, int rank) {
  std::vector<uint8_t> bytes;
  comm.recv(bytes, rank, kTagReplyHeader);
  Reply out;
  out.header = nlohmann::json::parse(bytes.begin(), bytes.end());
  comm.recv(out.payload, rank, kTagReplyPayload);  // unsigned char is uint8_t: straight into the reply
  return out;
}

// BatchReplies Public Methods

// One entry of a peer's slot: a futex word, the reply's sizes, then its header text and payload.
struct BatchReplies::Slot {
  uint32_t full;                // 0: empty (rank q may write), 1: a reply is in (rank 0 may read)
  uint32_t payload_by_mpi;      // 1: the payload did not fit and follows through MPI
  uint64_t header_bytes;        // header text in data[]
  uint64_t payload_bytes;       // payload after it in data[] (unless payload_by_mpi)
  unsigned char data[1];        // slot_bytes_ of them
};

BatchReplies::BatchReplies(Communicator& comm, size_t slot_bytes)
    : comm_(comm), slot_bytes_(slot_bytes), slots_(comm.size(), nullptr), asked_(comm.size(), false),
      seq_(comm.size(), 0) {}

BatchReplies::~BatchReplies() {
  for (Slot* s : slots_)
    if (s) ::munmap(s, kEntries * stride());
}

size_t BatchReplies::stride() const { return (offsetof(Slot, data) + slot_bytes_ + 63) / 64 * 64; }

BatchReplies::Slot* BatchReplies::entry(int peer, uint64_t seq) const {
  return reinterpret_cast<Slot*>(reinterpret_cast<unsigned char*>(slots_[peer]) + (seq % kEntries) * stride());
}

bool BatchReplies::shared_with(int rank) const { return slots_.at(comm_.rank() == 0 ? rank : 0) != nullptr; }

BatchReplies::Slot* BatchReplies::connect(int rank) {
  const int peer = comm_.rank() == 0 ? rank : 0;
  if (asked_.at(peer)) return slots_[peer];
  asked_[peer] = true;
  const size_t bytes = kEntries * stride();
  if (comm_.rank() == 0) {
    // A name no other pool or test uses: pid, this object, the peer.
    const std::string name = "/sw-replies-" + std::to_string(::getpid()) + "-" +
                             std::to_string(reinterpret_cast<uintptr_t>(this)) + "-" + std::to_string(rank);
    void* page = MAP_FAILED;
    const int fd = ::shm_open(name.c_str(), O_RDWR | O_CREAT | O_EXCL, 0600);
    if (fd >= 0) {
      if (::ftruncate(fd, static_cast<off_t>(bytes)) == 0)
        page = ::mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
      ::close(fd);
    }
    const std::string offer = page == MAP_FAILED ? std::string() : name + "\n" + comm_.host_name();
    comm_.send(offer.data(), offer.size(), rank, kTagSlotName);
    std::vector<uint8_t> ack;
    comm_.recv(ack, rank, kTagSlotAck);
    if (fd >= 0) ::shm_unlink(name.c_str());  // both hold it mapped now (or q never will)
    if (page != MAP_FAILED && ack.size() == 1 && ack[0] == 1) {
      slots_[peer] = static_cast<Slot*>(page);
    } else if (page != MAP_FAILED) {
      ::munmap(page, bytes);
    }
    return slots_[peer];
  }
  std::vector<uint8_t> offer;
  comm_.recv(offer, 0, kTagSlotName);
  const std::string text(offer.begin(), offer.end());
  const size_t cut = text.find('\n');
  void* page = MAP_FAILED;
  if (cut != std::string::npos && text.substr(cut + 1) == comm_.host_name()) {  // the same host's shared memory
    const int fd = ::shm_open(text.substr(0, cut).c_str(), O_RDWR, 0600);
    if (fd >= 0) {
      page = ::mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
      ::close(fd);
    }
  }
  const uint8_t ack = page == MAP_FAILED ? 0 : 1;
  comm_.send(&ack, 1, 0, kTagSlotAck);
  if (page != MAP_FAILED) slots_[peer] = static_cast<Slot*>(page);
  return slots_[peer];
}

void BatchReplies::send_to_root(const Reply& reply, bool wait_taken) {
  if (!connect(0)) {
    send_reply_to_root(comm_, reply);
    return;
  }
  // The entries go round: this one is free once rank 0 has taken the reply kEntries before it.
  Slot* slot = entry(0, seq_[0]++);
  while (__atomic_load_n(&slot->full, __ATOMIC_ACQUIRE) != 0) futex_wait(&slot->full, 1);
  const std::string h = reply.header.dump();
  const bool fits = h.size() + reply.payload.size() <= slot_bytes_;
  if (h.size() > slot_bytes_) {  // not even the header: all of it through MPI (rank 0 reads the flag first)
    slot->payload_by_mpi = 2;
  } else {
    std::memcpy(slot->data, h.data(), h.size());
    if (fits && !reply.payload.empty()) std::memcpy(slot->data + h.size(), reply.payload.data(), reply.payload.size());
    slot->header_bytes = h.size();
    slot->payload_bytes = fits ? reply.payload.size() : 0;
    slot->payload_by_mpi = fits ? 0 : 1;
  }
  const uint32_t by_mpi = slot->payload_by_mpi;
  __atomic_store_n(&slot->full, 1, __ATOMIC_RELEASE);
  futex_wake_all(&slot->full);
  if (by_mpi == 2) {
    send_reply_to_root(comm_, reply);
  } else if (by_mpi == 1) {
    comm_.send(reply.payload.data(), reply.payload.size(), 0, kTagReplyPayload);
  } else if (wait_taken) {
    // Asleep until rank 0 has taken it. Rank 0 broadcasts the next batch only after that (it answers its own
    // frame, then takes the others' replies), so a rank that returned now would wait for that broadcast in the
    // wake signal's spin (futex_wake_signal.h: 2 ms once a request has arrived, as under many clients), on the
    // cores rank 0, the server and the clients share: a fifth of rank 1's CPU at 8 clients (perf).
    this->wait_taken();
  }
}

void BatchReplies::connect_all() {
  if (comm_.rank() != 0) {
    connect(0);
    return;
  }
  for (int q = 1; q < comm_.size(); ++q) connect(q);
}

void BatchReplies::wait_taken() {
  if (comm_.rank() == 0 || !slots_[0] || seq_[0] == 0) return;
  Slot* last = entry(0, seq_[0] - 1);  // rank 0 takes them in order: the last one taken means all are
  while (__atomic_load_n(&last->full, __ATOMIC_ACQUIRE) != 0) futex_wait(&last->full, 1);
}

bool BatchReplies::ready_from(int rank) const {
  if (!asked_.at(rank) || !slots_[rank]) return false;  // connect() would wait for rank q's first send_to_root
  return __atomic_load_n(&entry(rank, seq_[rank])->full, __ATOMIC_ACQUIRE) != 0;
}

Reply BatchReplies::receive_from(int rank) {
  if (!connect(rank)) return receive_reply_from(comm_, rank);
  Slot* slot = entry(rank, seq_[rank]++);
  while (__atomic_load_n(&slot->full, __ATOMIC_ACQUIRE) == 0) futex_wait(&slot->full, 0);  // asleep until in
  Reply out;
  const uint32_t by_mpi = slot->payload_by_mpi;
  if (by_mpi == 2) {
    __atomic_store_n(&slot->full, 0, __ATOMIC_RELEASE);
    futex_wake_all(&slot->full);
    return receive_reply_from(comm_, rank);
  }
  const unsigned char* at = slot->data;
  out.header = nlohmann::json::parse(at, at + slot->header_bytes);
  if (!by_mpi) out.payload.assign(at + slot->header_bytes, at + slot->header_bytes + slot->payload_bytes);
  __atomic_store_n(&slot->full, 0, __ATOMIC_RELEASE);  // rank q may write a reply here again
  futex_wake_all(&slot->full);
  if (by_mpi) comm_.recv(out.payload, rank, kTagReplyPayload);
  return out;
}

// FrameClaims Public Methods

// The shared page. The claim counter and the frames published carry the batch's number in their high 32
// bits, so a claim never takes a frame of another batch (a compare-and-swap of both at once). version is the
// futex the ranks without a frame sleep on (moved by every start, add and close); closed is the number of the
// last closed batch; left counts the ranks q done with the batch. Then who took each frame (rank + 1; 0: not
// written yet) and the added frames' headers.
struct FrameClaims::Page {
  uint64_t next;
  unsigned char pad0[56];  // the counter alone on its cache line
  uint64_t published;
  uint32_t version;
  uint32_t closed;
  uint32_t left;
  unsigned char pad1[44];
  int32_t by[kMaxFrames];
  uint32_t text_at[kMaxFrames];
  uint32_t text_bytes[kMaxFrames];
  char text[kTextBytes];
};

namespace {
constexpr uint64_t tagged(uint32_t batch, uint64_t count) { return (uint64_t(batch) << 32) | count; }
constexpr uint32_t batch_of(uint64_t v) { return uint32_t(v >> 32); }
constexpr uint64_t count_of(uint64_t v) { return v & 0xffffffffu; }
}  // namespace

FrameClaims::FrameClaims(Communicator& comm) : comm_(comm) {
  if (comm.size() < 2 || !comm.same_host()) return;
  // Rank 0's name, unique per pool and object. Not mapped on some rank: every rank keeps to the fixed share.
  const std::string name = comm.rank() == 0 ? "/sw-claims-" + std::to_string(::getpid()) + "-" +
                                                  std::to_string(reinterpret_cast<uintptr_t>(this))
                                            : "";
  mapping_ = map_shared_page(comm, name, sizeof(Page));
  // A new object is zero-filled: batch 0, nothing published, nobody written.
  page_ = static_cast<Page*>(mapping_.data());
}

FrameClaims::~FrameClaims() = default;

// The page changed (a batch started, a frame added, the batch closed): the ranks asleep in claim() look again.
void FrameClaims::wake_claimers() {
  __atomic_fetch_add(&page_->version, 1u, __ATOMIC_ACQ_REL);
  futex_wake_all(&page_->version);
}

void FrameClaims::start(size_t frames) {
  if (frames > kMaxFrames) throw std::invalid_argument("frame claims: a batch of more than kMaxFrames frames");
  ++batch_;
  first_ = frames;
  if (comm_.rank() != 0) return;  // the others wait in claim() until rank 0 has started it
  text_used_ = 0;
  __atomic_store_n(&page_->left, 0u, __ATOMIC_RELAXED);
  __atomic_store_n(&page_->next, tagged(batch_, 0), __ATOMIC_RELEASE);
  __atomic_store_n(&page_->published, tagged(batch_, frames), __ATOMIC_RELEASE);
  wake_claimers();
}

size_t FrameClaims::claim() {
  const bool root = comm_.rank() == 0;
  while (true) {
    const uint32_t v = __atomic_load_n(&page_->version, __ATOMIC_ACQUIRE);  // before the checks: no lost wake-up
    const uint64_t pub = __atomic_load_n(&page_->published, __ATOMIC_ACQUIRE);
    if (batch_of(pub) == batch_) {
      uint64_t c = __atomic_load_n(&page_->next, __ATOMIC_ACQUIRE);
      if (batch_of(c) == batch_ && count_of(c) < count_of(pub)) {
        if (__atomic_compare_exchange_n(&page_->next, &c, c + 1, false, __ATOMIC_ACQ_REL, __ATOMIC_ACQUIRE)) {
          __atomic_store_n(&page_->by[count_of(c)], comm_.rank() + 1, __ATOMIC_RELEASE);
          return static_cast<size_t>(count_of(c));
        }
        continue;  // another rank took it: look again
      }
      if (__atomic_load_n(&page_->closed, __ATOMIC_ACQUIRE) == batch_) return kNone;
      if (root) return kRunDry;
    }
    futex_wait(&page_->version, v);  // not started yet, or every frame taken and more may come
  }
}

bool FrameClaims::add(const std::string& header) {
  const uint64_t k = count_of(__atomic_load_n(&page_->published, __ATOMIC_ACQUIRE));
  if (k >= kMaxFrames || text_used_ + header.size() > kTextBytes) return false;
  std::memcpy(page_->text + text_used_, header.data(), header.size());
  page_->text_at[k] = static_cast<uint32_t>(text_used_);
  page_->text_bytes[k] = static_cast<uint32_t>(header.size());
  text_used_ += header.size();
  __atomic_store_n(&page_->published, tagged(batch_, k + 1), __ATOMIC_RELEASE);
  wake_claimers();
  return true;
}

void FrameClaims::close() {
  __atomic_store_n(&page_->closed, batch_, __ATOMIC_RELEASE);
  wake_claimers();
}

size_t FrameClaims::frames() const {
  const uint64_t pub = __atomic_load_n(&page_->published, __ATOMIC_ACQUIRE);
  return batch_of(pub) == batch_ ? static_cast<size_t>(count_of(pub)) : first_;
}

std::string FrameClaims::header(size_t k) const {
  if (k < first_ || k >= frames()) throw std::out_of_range("frame claims: no added frame " + std::to_string(k));
  return std::string(page_->text + page_->text_at[k], page_->text_bytes[k]);
}

void FrameClaims::leave() {
  if (comm_.rank() != 0) {
    __atomic_fetch_add(&page_->left, 1u, __ATOMIC_ACQ_REL);
    futex_wake_all(&page_->left);
    return;
  }
  const uint32_t others = static_cast<uint32_t>(comm_.size() - 1);
  for (uint32_t l; (l = __atomic_load_n(&page_->left, __ATOMIC_ACQUIRE)) < others;) futex_wait(&page_->left, l);
}

int FrameClaims::claimed_by(size_t k, bool wait) {
  int32_t* at = &page_->by[k];
  int32_t by = __atomic_load_n(at, __ATOMIC_ACQUIRE);
  while (by == 0 && wait) {  // claimed (the batch is closed and every frame taken) but not written yet: a moment
    ::sched_yield();
    by = __atomic_load_n(at, __ATOMIC_ACQUIRE);
  }
  if (by == 0) return -1;
  __atomic_store_n(at, 0, __ATOMIC_RELEASE);  // read once (rank 0 keeps it), so the next batch finds it 0
  return by - 1;
}

}  // namespace sw
