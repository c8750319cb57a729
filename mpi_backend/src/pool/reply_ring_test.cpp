// reply_ring_test.cpp: the reply ring's slot protocol, with the test acting as the server (the
// attach table, the seq checks and the releases server/app/pool_client.py does).
#include "pool/reply_ring.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <cstring>
#include <set>

namespace sw {
namespace {

using namespace ring_layout;

// The server's side of one ring, through a mapping of its own (as pool_client.py maps /proc/PID/fd/FD).
class ServerView {
 public:
  explicit ServerView(const ReplyRing& ring) : bytes_(ring.bytes()) {
    const std::string path = ring.offer()["path"];
    const int fd = ::open(path.c_str(), O_RDWR);
    EXPECT_GE(fd, 0) << path;
    base_ = static_cast<unsigned char*>(::mmap(nullptr, bytes_, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0));
    ::close(fd);
    EXPECT_NE(base_, MAP_FAILED);
  }
  ~ServerView() { ::munmap(base_, bytes_); }

  void attach(uint32_t entry, const std::string& id) {
    unsigned char* e = base_ + kEntryTable + entry * kEntryBytes;
    __atomic_store_n(reinterpret_cast<uint32_t*>(e), 0u, __ATOMIC_RELEASE);
    std::memcpy(e + 8, id.data(), id.size());
    __atomic_store_n(reinterpret_cast<uint32_t*>(e), static_cast<uint32_t>(id.size()), __ATOMIC_RELEASE);
  }
  uint64_t written(uint32_t k) const { return word(kSlotTable + k * kSlotWordBytes); }
  void release(const RingRef& r) {
    __atomic_store_n(reinterpret_cast<uint64_t*>(base_ + kSlotTable + r.slot * kSlotWordBytes + 32), r.seq,
                     __ATOMIC_RELEASE);
  }
  // The payload the header names, or empty when the slot no longer holds it (the server's two seq checks).
  std::vector<unsigned char> read(const RingRef& r) const {
    if (written(r.slot) != r.seq) return {};
    std::vector<unsigned char> out(base_ + r.offset, base_ + r.offset + r.length);
    if (written(r.slot) != r.seq) return {};
    return out;
  }
  uint64_t word(size_t at) const { return __atomic_load_n(reinterpret_cast<uint64_t*>(base_ + at), __ATOMIC_ACQUIRE); }
  const unsigned char* base() const { return base_; }

 private:
  size_t bytes_;
  unsigned char* base_;
};

std::vector<unsigned char> pattern(size_t n, unsigned char seed) {
  std::vector<unsigned char> v(n);
  for (size_t i = 0; i < n; ++i) v[i] = static_cast<unsigned char>(seed + i * 7);
  return v;
}

TEST(ReplyRing, OfferNamesTheRingAndItsNonce) {
  ReplyRing ring(4, 4096);
  ServerView server(ring);
  EXPECT_EQ(std::memcmp(server.base() + kMagicAt, kMagic, 8), 0);
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(server.word(kNonceAt)));
  EXPECT_EQ(ring.offer()["nonce"], hex);
  EXPECT_EQ(ring.offer()["bytes"], kHeaderBytes + 4 * 4096);
  EXPECT_EQ(server.word(kDataAt), kHeaderBytes);
  EXPECT_EQ(server.word(kSlotBytesAt), 4096u);
  // Sealed at its size: nobody grows the ring past its bound.
  const int fd = ::open(ring.offer()["path"].get<std::string>().c_str(), O_RDWR);
  ASSERT_GE(fd, 0);
  EXPECT_NE(::ftruncate(fd, static_cast<off_t>(ring.bytes() * 2)), 0);
  ::close(fd);
}

TEST(ReplyRing, OnlyAttachedClientsGetSlots) {
  ReplyRing ring(2, 4096);
  ServerView server(ring);
  const std::vector<unsigned char> img = pattern(1000, 3);
  EXPECT_FALSE(ring.write("server-a", img.data(), img.size()));  // not attached yet: the bytes over ZeroMQ
  server.attach(1, "server-a");
  std::optional<RingRef> r = ring.write("server-a", img.data(), img.size());
  ASSERT_TRUE(r);
  EXPECT_EQ(r->slot, 0u);
  EXPECT_EQ(r->offset, kHeaderBytes);
  EXPECT_EQ(server.read(*r), img);
  EXPECT_FALSE(ring.write("server-b", img.data(), img.size()));  // another client on the same pool
  EXPECT_FALSE(ring.write("server-a", img.data(), 0));           // nothing to place
}

TEST(ReplyRing, ReplyLargerThanASlotFallsBack) {
  ReplyRing ring(2, 4096);
  ServerView server(ring);
  server.attach(0, "s");
  const std::vector<unsigned char> big = pattern(4097, 1), full = pattern(4096, 2);
  EXPECT_FALSE(ring.write("s", big.data(), big.size()));
  std::optional<RingRef> r = ring.write("s", full.data(), full.size());
  ASSERT_TRUE(r);
  EXPECT_EQ(server.read(*r), full);
}

TEST(ReplyRing, SlotsAreReusedLowestFirstOnceReleased) {
  ReplyRing ring(3, 4096);
  ServerView server(ring);
  server.attach(0, "s");
  std::set<uint64_t> seqs;
  std::vector<RingRef> held;
  for (unsigned char n = 0; n < 3; ++n) {  // none released: slots 0, 1, 2 in turn
    const std::vector<unsigned char> img = pattern(100 + n, n);
    std::optional<RingRef> r = ring.write("s", img.data(), img.size());
    ASSERT_TRUE(r);
    EXPECT_EQ(r->slot, n);
    EXPECT_EQ(server.read(*r), img);
    seqs.insert(r->seq);
    held.push_back(*r);
  }
  const std::vector<unsigned char> img = pattern(64, 9);
  EXPECT_FALSE(ring.write("s", img.data(), img.size()));  // every slot waits for the server: bytes, never a wait
  server.release(held[1]);
  std::optional<RingRef> r = ring.write("s", img.data(), img.size());
  ASSERT_TRUE(r);
  EXPECT_EQ(r->slot, 1u);
  EXPECT_TRUE(seqs.insert(r->seq).second);  // a seq never used before
  EXPECT_TRUE(server.read(held[1]).empty());  // the old header's seq no longer matches: seen, never served
  EXPECT_EQ(server.read(*r), img);
  EXPECT_EQ(server.read(held[0]), pattern(100, 0));  // the others untouched
  server.release(held[0]);
  server.release(*r);
  std::optional<RingRef> again = ring.write("s", img.data(), img.size());
  ASSERT_TRUE(again);
  EXPECT_EQ(again->slot, 0u);  // one client in turn keeps to slot 0
}

TEST(ReplyRing, SlotsOfAClientThatLeftComeBack) {
  ReplyRing ring(2, 4096);
  ServerView server(ring);
  server.attach(0, "old");
  const std::vector<unsigned char> img = pattern(200, 5);
  ASSERT_TRUE(ring.write("old", img.data(), img.size()));
  ASSERT_TRUE(ring.write("old", img.data(), img.size()));
  server.attach(1, "heartbeat");  // another client beside it takes nothing back
  EXPECT_FALSE(ring.write("heartbeat", img.data(), img.size()));
  server.attach(0, "new");  // a restarted server takes the old one's entry: its unreleased slots are free
  std::optional<RingRef> r = ring.write("new", img.data(), img.size());
  ASSERT_TRUE(r);
  EXPECT_EQ(r->slot, 0u);
  EXPECT_FALSE(ring.write("old", img.data(), img.size()));
}

TEST(ReplyRing, GoesWithItsLastMapping) {
  std::string path;
  int fd = -1;
  {
    ReplyRing ring(2, 4096);
    path = ring.offer()["path"];
    fd = ring.fd();
    char link[256] = {};
    ASSERT_GT(::readlink(path.c_str(), link, sizeof link - 1), 0);
    EXPECT_NE(std::string(link).find("memfd:shearwater-replies-"), std::string::npos) << link;  // no /dev/shm file
  }
  char link[256] = {};
  const ssize_t n = ::readlink(("/proc/self/fd/" + std::to_string(fd)).c_str(), link, sizeof link - 1);
  EXPECT_TRUE(n < 0 || std::string(link).find("shearwater-replies") == std::string::npos) << link;  // closed
}

}  // namespace
}  // namespace sw
