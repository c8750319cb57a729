// reply_ring.h: reply images in shared memory: rank 0 writes a reply's payload into a slot
// of a ring the server maps once; only the header, naming the slot, goes over ZeroMQ.
//
// Shipping a 512x512 RGBA frame (1 MiB) through ZeroMQ's ipc cost 0.3-0.5 ms per
// request on this host (a write into the socket, a read out of it, a 1 MiB message
// allocated in the server). Through the ring it is one memcpy on each side.
//
// The ring is a memfd (never a file in /dev/shm: it goes with the last process that
// maps it, so a pool or server that dies leaks nothing), sized once: `slots` slots of
// `slot_bytes` each behind one page of header. Rank 0 offers it in its ping replies
// (`reply_ring`: /proc/PID/fd/FD, its size and a random nonce); a server on the same
// host opens that path, checks the nonce in the header (on another host, or in another
// pid namespace, the path is some other file or none) and writes its DEALER's routing id
// into a free entry of the attach table. From then on rank 0 answers that routing id's
// replies through the ring; any other client, a reply larger than a slot, or a ring
// with no slot free gets the payload over ZeroMQ as before.
//
// A slot: rank 0 stores written = 0, copies the payload, stores written = seq (a number
// used once); the reply header says {slot, offset, length, seq}. The server checks
// written == seq and sends the slot's bytes from the map itself (no copy out); when the
// last view of them is gone it stores released = seq. A slot is free when released ==
// written, or when the client it was written for has left the attach table (it detaches
// only once none of its views is left). A client that finds the table full does not
// attach (it never takes another's entry: that client's views may still be sending).
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

namespace sw {

// ReplyRingLayout Definition: the shared header's offsets (the server's pool_client.py has the same numbers).
namespace ring_layout {
constexpr char kMagic[9] = "SWRING01";              // the header's first 8 bytes
constexpr size_t kMagicAt = 0;                      // 8 bytes
constexpr size_t kNonceAt = 8;                      // u64, random per ring
constexpr size_t kSlotsAt = 16;                     // u32 slot count
constexpr size_t kEntriesAt = 20;                   // u32 attach entries
constexpr size_t kSlotBytesAt = 24;                 // u64 bytes per slot
constexpr size_t kDataAt = 32;                      // u64 offset of slot 0's bytes (the header's size)
constexpr size_t kEntryTable = 64;                  // attach entries from here, kEntryBytes each
constexpr size_t kEntryBytes = 64;                  // u32 id length (0: free), u32 spare, then the id
constexpr size_t kEntryIdMax = kEntryBytes - 8;     // longest routing id an entry holds
constexpr uint32_t kEntries = 4;                    // clients attached at once (requests and heartbeat: 2)
constexpr size_t kSlotTable = kEntryTable + kEntries * kEntryBytes;  // slot words from here, kSlotWordBytes each
constexpr size_t kSlotWordBytes = 64;               // u64 written (rank 0) at +0, u64 released (the server) at +32
constexpr uint32_t kMaxSlots = 48;                  // slot words that fit in the header page
constexpr size_t kHeaderBytes = 4096;               // slot 0's bytes start here
}  // namespace ring_layout

// RingRef Definition: where a reply's payload sits in the ring.
struct RingRef {
  uint32_t slot = 0;    // slot index
  uint64_t offset = 0;  // bytes from the ring's start
  uint64_t length = 0;  // payload bytes
  uint64_t seq = 0;     // the slot's written word while it holds this payload (never 0, never reused)
  nlohmann::json to_json() const;  // {"slot", "offset", "length", "seq"}: the reply header's `ring`
};

// ReplyRing Definition: rank 0's side. One thread calls write(); the offer may be read from another.
class ReplyRing {
 public:
  // Makes and maps the memfd (throws std::runtime_error when the system cannot). slots <= kMaxSlots.
  ReplyRing(uint32_t slots, size_t slot_bytes);
  ~ReplyRing();
  ReplyRing(const ReplyRing&) = delete;
  ReplyRing& operator=(const ReplyRing&) = delete;

  // The ping reply's `reply_ring`: {"path": "/proc/PID/fd/FD", "bytes", "nonce" (16 hex digits)}.
  const nlohmann::json& offer() const { return offer_; }
  // Copies `payload` into a free slot if `client` (a routing id) is attached and it fits; nullopt: send the bytes.
  std::optional<RingRef> write(std::string_view client, const unsigned char* payload, size_t bytes);

  size_t bytes() const { return bytes_; }      // the whole mapping
  unsigned char* base() const { return base_; }  // its start (tests act as the server through it)
  int fd() const { return fd_; }

 private:
  int attached_entry(std::string_view client) const;  // entry index holding `client`, or -1
  bool slot_free(uint32_t k) const;

  uint32_t slots_;
  size_t slot_bytes_;
  size_t bytes_;
  int fd_ = -1;
  unsigned char* base_ = nullptr;
  uint64_t next_seq_ = 1;
  std::vector<std::string> owner_;  // by slot: the routing id its unreleased payload was written for
  nlohmann::json offer_;
};

// Makes the ring swpool's rank 0 offers, or null (with a message on stderr) when slots is 0 or it cannot be made.
std::unique_ptr<ReplyRing> make_reply_ring(uint32_t slots, size_t slot_bytes);

}  // namespace sw
