// loopback_comm_test.cpp: the in-process communicator's collectives, point to point, split, failures.
#include "comm/loopback_comm.h"

#include <gtest/gtest.h>

#include <atomic>
#include <numeric>
#include <stdexcept>

namespace sw {
namespace {

std::vector<uint8_t> pattern(int a, int b, size_t n) {
  std::vector<uint8_t> v;
  v.reserve(n);
  for (size_t i = 0; i < n; ++i) v.push_back(uint8_t(a * 31 + b * 7 + i));
  return v;
}

TEST(Loopback, CollectivesAtOddSizes) {
  for (int P : {1, 2, 3, 5, 8}) {
    run_loopback(P, [P](Communicator& c) {
      const int me = c.rank();
      EXPECT_EQ(c.size(), P);
      // broadcast from the last rank
      std::vector<uint8_t> b = me == P - 1 ? pattern(9, 9, 100) : std::vector<uint8_t>{1, 2};
      c.broadcast(b, P - 1);
      EXPECT_EQ(b, pattern(9, 9, 100));
      // gatherv: rank r sends 3r bytes (rank 0 nothing)
      std::vector<uint8_t> mine = pattern(me, 0, 3 * me), all;
      std::vector<size_t> counts;
      c.gatherv(mine.data(), mine.size(), 0, all, counts);
      if (me == 0) {
        std::vector<uint8_t> want;
        for (int r = 0; r < P; ++r) {
          auto p = pattern(r, 0, 3 * r);
          want.insert(want.end(), p.begin(), p.end());
          EXPECT_EQ(counts[r], size_t(3 * r));
        }
        EXPECT_EQ(all, want);
      } else {
        EXPECT_TRUE(all.empty());
        EXPECT_TRUE(counts.empty());
      }
      // alltoallv: (me, d) sends (me + 2d) % 4 bytes
      std::vector<size_t> sc(P);
      std::vector<uint8_t> send;
      for (int d = 0; d < P; ++d) {
        sc[d] = (me + 2 * d) % 4;
        auto p = pattern(me, d, sc[d]);
        send.insert(send.end(), p.begin(), p.end());
      }
      std::vector<uint8_t> recv;
      std::vector<size_t> rc;
      c.alltoallv(send.data(), sc, recv, rc);
      std::vector<uint8_t> want;
      for (int s = 0; s < P; ++s) {
        auto p = pattern(s, me, (s + 2 * me) % 4);
        want.insert(want.end(), p.begin(), p.end());
        EXPECT_EQ(rc[s], size_t((s + 2 * me) % 4));
      }
      EXPECT_EQ(recv, want);
      // sendrecv around a ring, one empty message
      std::vector<uint8_t> ring = pattern(me, 1, me == 1 ? 0 : 17), got;
      c.sendrecv(ring.data(), ring.size(), (me + 1) % P, 5, got, (me + P - 1) % P, 5);
      const int from = (me + P - 1) % P;
      EXPECT_EQ(got, pattern(from, 1, from == 1 ? 0 : 17));
      // reductions
      double d[3] = {double(me), -double(me), 0.5};
      c.allreduce(d, 3, ReduceOp::max);
      EXPECT_EQ(d[0], P - 1);
      EXPECT_EQ(d[1], 0);
      int64_t s = c.allreduce(int64_t(me + 1), ReduceOp::sum);
      EXPECT_EQ(s, int64_t(P) * (P + 1) / 2);
      EXPECT_EQ(c.allreduce(double(me), ReduceOp::min), 0.0);
      c.barrier();
    });
  }
}

TEST(Loopback, BytesSentCountsPayloadToOthers) {
  run_loopback(3, [](Communicator& c) {
    std::vector<uint8_t> x(10, 1), y;
    std::vector<size_t> counts;
    c.gatherv(x.data(), x.size(), 0, y, counts);
    EXPECT_EQ(c.bytes_sent(), c.rank() == 0 ? 0u : 10u);
    const uint64_t before = c.bytes_sent();
    c.send(x.data(), 4, c.rank(), 0);  // to itself: not counted
    c.recv(y, c.rank(), 0);
    EXPECT_EQ(y.size(), 4u);
    EXPECT_EQ(c.bytes_sent(), before);
  });
}

// The idle-friendly broadcast gives what broadcast gives, and counts the same bytes.
TEST(Loopback, IdleBroadcastEqualsBroadcastAndRanksShareTheHost) {
  for (int P : {1, 2, 3, 5}) {
    run_loopback(P, [P](Communicator& c) {
      for (int root = 0; root < P; ++root) {
        const uint64_t before = c.bytes_sent();
        std::vector<uint8_t> b = c.rank() == root ? pattern(root, 4, 40 + root) : std::vector<uint8_t>{7};
        c.broadcast_idle(b, root, IdleWait{});
        EXPECT_EQ(b, pattern(root, 4, 40 + root));
        EXPECT_EQ(c.bytes_sent() - before, c.rank() == root ? uint64_t(40 + root) * (P - 1) : 0u);
      }
      EXPECT_FALSE(c.host_name().empty());
      EXPECT_TRUE(c.same_host());
    });
  }
}

TEST(Loopback, SplitMakesIndependentSubCommunicators) {
  run_loopback(5, [](Communicator& c) {
    auto sub = c.split(c.rank() % 2, -c.rank());  // key reverses the order
    ASSERT_TRUE(sub);
    const int n = c.rank() % 2 ? 2 : 3;  // odd ranks {1, 3}, even {0, 2, 4}
    EXPECT_EQ(sub->size(), n);
    int64_t sum = sub->allreduce(int64_t(c.rank()), ReduceOp::sum);
    EXPECT_EQ(sum, c.rank() % 2 ? 4 : 6);
    // rank 0 of the sub-communicator is the highest world rank of the color
    std::vector<uint8_t> b{uint8_t(c.rank())};
    sub->broadcast(b, 0);
    EXPECT_EQ(b[0], c.rank() % 2 ? 3 : 4);
    // the same tag on both communicators does not mix
    std::vector<uint8_t> v{uint8_t(c.rank())}, got;
    sub->sendrecv(v.data(), 1, (sub->rank() + 1) % n, 0, got, (sub->rank() + n - 1) % n, 0);
    c.sendrecv(v.data(), 1, (c.rank() + 1) % 5, 0, got, (c.rank() + 4) % 5, 0);
    EXPECT_EQ(got[0], (c.rank() + 4) % 5);
    auto none = c.split(c.rank() == 0 ? -1 : 0, 0);
    EXPECT_EQ(bool(none), c.rank() != 0);
  });
}

TEST(Loopback, FirstExceptionIsRethrownAndBlockedRanksRelease) {
  EXPECT_THROW(run_loopback(4,
                            [](Communicator& c) {
                              if (c.rank() == 2) throw std::runtime_error("rank 2 failed");
                              std::vector<uint8_t> x;
                              c.recv(x, 2, 0);  // would wait forever
                            }),
               std::runtime_error);
  try {
    run_loopback(3, [](Communicator& c) {
      if (c.rank() == 1) throw std::domain_error("mine");
      c.barrier();
    });
    FAIL();
  } catch (const std::domain_error& e) {
    EXPECT_STREQ(e.what(), "mine");
  }
}

TEST(Loopback, UnreceivedMessagesAreReported) {
  EXPECT_THROW(run_loopback(2,
                            [](Communicator& c) {
                              uint8_t b = 1;
                              if (c.rank() == 0) c.send(&b, 1, 1, 3);
                            }),
               std::logic_error);
  EXPECT_THROW(run_loopback(1, [](Communicator& c) { c.send(nullptr, 0, 0, -1); }), std::invalid_argument);
}

}  // namespace
}  // namespace sw
