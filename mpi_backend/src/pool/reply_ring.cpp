// reply_ring.cpp: the reply ring's memfd, its offer and rank 0's slot writes.
#include "pool/reply_ring.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <random>
#include <stdexcept>

namespace sw {

namespace {

using namespace ring_layout;

uint64_t* word64(unsigned char* base, size_t at) { return reinterpret_cast<uint64_t*>(base + at); }
uint32_t* word32(unsigned char* base, size_t at) { return reinterpret_cast<uint32_t*>(base + at); }

uint64_t load(unsigned char* base, size_t at) { return __atomic_load_n(word64(base, at), __ATOMIC_ACQUIRE); }
void store(unsigned char* base, size_t at, uint64_t v) { __atomic_store_n(word64(base, at), v, __ATOMIC_RELEASE); }

size_t written_at(uint32_t k) { return kSlotTable + k * kSlotWordBytes; }
size_t released_at(uint32_t k) { return kSlotTable + k * kSlotWordBytes + 32; }

}  // namespace

nlohmann::json RingRef::to_json() const {
  return {{"slot", slot}, {"offset", offset}, {"length", length}, {"seq", seq}};
}

ReplyRing::ReplyRing(uint32_t slots, size_t slot_bytes)
    : slots_(slots), slot_bytes_(slot_bytes), bytes_(kHeaderBytes + slots * slot_bytes), owner_(slots) {
  if (slots == 0 || slots > kMaxSlots) throw std::runtime_error("reply ring: 1 to 48 slots");
  if (slot_bytes == 0 || slot_bytes % 64 != 0) throw std::runtime_error("reply ring: slot bytes a multiple of 64");
  const std::string name = "shearwater-replies-" + std::to_string(::getpid());  // /proc/PID/fd/FD's link names it
  fd_ = ::memfd_create(name.c_str(), MFD_CLOEXEC | MFD_ALLOW_SEALING);
  if (fd_ < 0) throw std::runtime_error(std::string("reply ring: memfd_create: ") + std::strerror(errno));
  // Sealed at its size: a client cannot grow it (the ring stays bounded) nor shrink it under rank 0's mapping.
  if (::ftruncate(fd_, static_cast<off_t>(bytes_)) != 0 ||
      ::fcntl(fd_, F_ADD_SEALS, F_SEAL_GROW | F_SEAL_SHRINK | F_SEAL_SEAL) != 0) {
    const int e = errno;
    ::close(fd_);
    throw std::runtime_error(std::string("reply ring: sizing the memfd: ") + std::strerror(e));
  }
  void* m = ::mmap(nullptr, bytes_, PROT_READ | PROT_WRITE, MAP_SHARED, fd_, 0);
  if (m == MAP_FAILED) {
    const int e = errno;
    ::close(fd_);
    throw std::runtime_error(std::string("reply ring: mmap: ") + std::strerror(e));
  }
  base_ = static_cast<unsigned char*>(m);  // zero-filled: every entry free, every slot released
  std::random_device rd;
  const uint64_t nonce = (static_cast<uint64_t>(rd()) << 32) ^ rd();
  std::memcpy(base_ + kMagicAt, kMagic, 8);
  *word64(base_, kNonceAt) = nonce;
  *word32(base_, kSlotsAt) = slots;
  *word32(base_, kEntriesAt) = kEntries;
  *word64(base_, kSlotBytesAt) = slot_bytes;
  *word64(base_, kDataAt) = kHeaderBytes;
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(nonce));
  offer_ = {{"path", "/proc/" + std::to_string(::getpid()) + "/fd/" + std::to_string(fd_)},
            {"bytes", bytes_},
            {"nonce", hex}};
}

ReplyRing::~ReplyRing() {
  if (base_) ::munmap(base_, bytes_);
  if (fd_ >= 0) ::close(fd_);  // the memory goes with the server's mapping, or now
}

int ReplyRing::attached_entry(std::string_view client) const {
  if (client.empty() || client.size() > kEntryIdMax) return -1;
  for (uint32_t e = 0; e < kEntries; ++e) {
    const size_t at = kEntryTable + e * kEntryBytes;
    const uint32_t len = __atomic_load_n(word32(base_, at), __ATOMIC_ACQUIRE);
    if (len == client.size() && std::memcmp(base_ + at + 8, client.data(), len) == 0) return static_cast<int>(e);
  }
  return -1;
}

bool ReplyRing::slot_free(uint32_t k) const {
  if (load(base_, released_at(k)) == load(base_, written_at(k))) return true;
  return attached_entry(owner_[k]) < 0;  // its client left the table: nobody will release it
}

std::optional<RingRef> ReplyRing::write(std::string_view client, const unsigned char* payload, size_t bytes) {
  if (bytes == 0 || bytes > slot_bytes_ || attached_entry(client) < 0) return std::nullopt;
  // The lowest free slot: one client in turn reuses slot 0, whose pages stay mapped and in cache.
  for (uint32_t k = 0; k < slots_; ++k) {
    if (!slot_free(k)) continue;
    RingRef ref{k, kHeaderBytes + k * slot_bytes_, bytes, next_seq_++};
    owner_[k].assign(client);
    store(base_, written_at(k), 0);  // a reader between here and the seq below sees neither seq
    std::atomic_thread_fence(std::memory_order_release);
    std::memcpy(base_ + ref.offset, payload, bytes);
    store(base_, written_at(k), ref.seq);
    return ref;
  }
  return std::nullopt;  // every slot waits for the server: the bytes go over ZeroMQ
}

std::unique_ptr<ReplyRing> make_reply_ring(uint32_t slots, size_t slot_bytes) {
  if (slots == 0) return nullptr;
  try {
    return std::make_unique<ReplyRing>(slots, slot_bytes);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "swpool: no reply ring (replies carry their bytes): %s\n", e.what());
    return nullptr;
  }
}

}  // namespace sw
