// frame_batch_test.cpp: a batch's broadcast format, and its replies' way to rank 0 (BatchReplies).
#include "pool/frame_batch.h"

#include <gtest/gtest.h>
#include <time.h>

#include <chrono>
#include <iterator>
#include <mutex>
#include <thread>
#include <vector>

#include "comm/loopback_comm.h"

namespace sw {
namespace {

// A render reply of rank q's n-th frame: a header naming both, a payload of `bytes` bytes from them.
Reply reply_of(int q, int n, size_t bytes) {
  Reply r;
  r.header = {{"ok", true}, {"rank", q}, {"frame", n}, {"timings_ms", {{"total", 1.5 * n}}}};
  r.payload.resize(bytes);
  for (size_t i = 0; i < bytes; ++i) r.payload[i] = static_cast<unsigned char>((i * 31 + q * 7 + n) & 0xff);
  return r;
}

// This thread's CPU time, ms.
double thread_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

// Forwards to a loopback rank, but says another host for ranks in `elsewhere` (BatchReplies then keeps to MPI).
class OtherHostComm final : public Communicator {
 public:
  OtherHostComm(Communicator& c, bool elsewhere) : c_(c), elsewhere_(elsewhere) {}
  int rank() const override { return c_.rank(); }
  int size() const override { return c_.size(); }
  void barrier() override { c_.barrier(); }
  void broadcast(std::vector<uint8_t>& b, int root) override { c_.broadcast(b, root); }
  void broadcast_without_spinning(std::vector<uint8_t>& b, int root, int us) override {
    c_.broadcast_without_spinning(b, root, us);
  }
  void gatherv(const void* d, size_t n, int root, std::vector<uint8_t>& r, std::vector<size_t>& c) override {
    c_.gatherv(d, n, root, r, c);
  }
  void alltoallv(const void* s, const std::vector<size_t>& sc, std::vector<uint8_t>& r,
                 std::vector<size_t>& rc) override {
    c_.alltoallv(s, sc, r, rc);
  }
  void send(const void* d, size_t n, int dst, int tag) override { c_.send(d, n, dst, tag); }
  void recv(std::vector<uint8_t>& out, int src, int tag) override { c_.recv(out, src, tag); }
  void sendrecv(const void* d, size_t n, int dst, int st, std::vector<uint8_t>& out, int src, int rt) override {
    c_.sendrecv(d, n, dst, st, out, src, rt);
  }
  void allreduce(double* v, int n, ReduceOp op) override { c_.allreduce(v, n, op); }
  void allreduce(int64_t* v, int n, ReduceOp op) override { c_.allreduce(v, n, op); }
  std::unique_ptr<Communicator> split(int color, int key) override { return c_.split(color, key); }
  std::string host_name() const override { return elsewhere_ ? "another-host" : c_.host_name(); }

 private:
  Communicator& c_;
  bool elsewhere_;
};

TEST(FrameBatch, BatchHeadersRoundTrip) {
  std::deque<WaitingRequest> waiting(3);
  waiting[0].header = R"({"type":"render","id":"a"})";
  waiting[1].header = "";
  waiting[2].header = std::string(70000, 'x');
  std::vector<uint8_t> wire;
  encode_batch(waiting, 3, wire);
  EXPECT_EQ(decode_batch(wire), (std::vector<std::string>{waiting[0].header, "", waiting[2].header}));
  encode_batch(waiting, 2, wire);
  EXPECT_EQ(decode_batch(wire).size(), 2u);
  wire.resize(wire.size() - 1);
  EXPECT_THROW(decode_batch(wire), std::runtime_error);
}

// Every rank q > 0 sends a reply per batch, rank 0 takes them in rank order: each arrives whole
// (header and payload), through the shared slot from the first reply on (one host), for replies
// that fit the slot, whose payload does not fit, and whose header does not fit either.
TEST(FrameBatch, RepliesReachRankZeroWholeThroughTheSharedSlot) {
  constexpr int P = 3;
  constexpr int kBatches = 12;
  constexpr size_t kSlot = 4096;  // small, so the larger replies overflow it
  const size_t sizes[] = {0, 1, 3000, 5000, 70000};  // payload bytes, by batch % 5: fits ... payload too big
  run_loopback(P, [&](Communicator& comm) {
    BatchReplies replies(comm, kSlot);
    for (int n = 0; n < kBatches; ++n) {
      comm.barrier();  // as the batch's broadcast would
      const size_t bytes = sizes[n % 5];
      if (comm.rank() != 0) {
        Reply r = reply_of(comm.rank(), n, bytes);
        if (n == 7) r.header["padding"] = std::string(kSlot + 10, 'p');  // not even the header fits
        replies.send_to_root(r);
        EXPECT_TRUE(replies.shared_with(0));
        continue;
      }
      for (int q = 1; q < P; ++q) {
        Reply got = replies.receive_from(q);
        const Reply want = reply_of(q, n, bytes);
        EXPECT_EQ(got.header["rank"], q);
        EXPECT_EQ(got.header["frame"], n);
        EXPECT_EQ(got.header["timings_ms"]["total"], 1.5 * n);
        EXPECT_EQ(got.header.contains("padding"), n == 7);
        EXPECT_EQ(got.payload, want.payload) << "rank " << q << " batch " << n;
        EXPECT_TRUE(replies.shared_with(q));
      }
    }
  });
}

// Rank 0 asks for a reply that rank 1 sends 300 ms later: it sleeps, it does not spin.
TEST(FrameBatch, RankZeroWaitsForAReplyWithoutSpinning) {
  run_loopback(2, [&](Communicator& comm) {
    BatchReplies replies(comm);
    for (int n = 0; n < 2; ++n) {  // the first reply sets the slot up; the second is the one timed
      comm.barrier();
      if (comm.rank() == 1) {
        if (n == 1) std::this_thread::sleep_for(std::chrono::milliseconds(300));
        replies.send_to_root(reply_of(1, n, 60000));
        continue;
      }
      const auto t0 = std::chrono::steady_clock::now();
      const double cpu0 = thread_cpu_ms();
      Reply got = replies.receive_from(1);
      const double waited_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      const double cpu_ms = thread_cpu_ms() - cpu0;
      EXPECT_EQ(got.payload, reply_of(1, n, 60000).payload);
      EXPECT_TRUE(replies.shared_with(1));
      if (n == 1) {
        EXPECT_GE(waited_ms, 250.0);
        EXPECT_LT(cpu_ms, 30.0) << "rank 0 spun while it waited " << waited_ms << " ms";
      }
    }
  });
}

// Rank 1's send returns once rank 0 has taken the reply (rank 0 broadcasts the next batch only after
// that), and rank 1 sleeps until then instead of going on to spin for that broadcast.
TEST(FrameBatch, RankQSleepsUntilRankZeroTookItsReply) {
  run_loopback(2, [&](Communicator& comm) {
    BatchReplies replies(comm);
    for (int n = 0; n < 2; ++n) {  // the first reply sets the slot up; the second is the one timed
      comm.barrier();
      if (comm.rank() == 0) {
        if (n == 1) std::this_thread::sleep_for(std::chrono::milliseconds(300));
        EXPECT_EQ(replies.receive_from(1).payload, reply_of(1, n, 60000).payload);
        continue;
      }
      const auto t0 = std::chrono::steady_clock::now();
      const double cpu0 = thread_cpu_ms();
      replies.send_to_root(reply_of(1, n, 60000));
      const double waited_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      const double cpu_ms = thread_cpu_ms() - cpu0;
      EXPECT_TRUE(replies.shared_with(0));
      if (n == 1) {
        EXPECT_GE(waited_ms, 250.0) << "rank 1 went on before rank 0 took its reply";
        EXPECT_LT(cpu_ms, 30.0) << "rank 1 spun while it waited " << waited_ms << " ms";
      }
    }
  });
}

// A rank q may send up to kEntries replies before rank 0 takes one (it does not wait for rank 0 between its
// frames of a batch); rank 0 then takes them whole and in the order they were sent, also across the ring's wrap.
TEST(FrameBatch, RankQSendsSeveralRepliesBeforeRankZeroTakesOne) {
  constexpr size_t K = BatchReplies::kEntries;
  run_loopback(2, [&](Communicator& comm) {
    BatchReplies replies(comm, 1 << 16);
    for (int round = 0; round < 3; ++round) {
      comm.barrier();
      if (comm.rank() == 1) {
        const auto t0 = std::chrono::steady_clock::now();
        for (size_t n = 0; n < K; ++n) replies.send_to_root(reply_of(1, int(round * K + n), 3000 + n), false);
        const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        if (round > 0) { EXPECT_LT(ms, 150.0) << "rank 1 waited for rank 0 while the ring had room"; }
        replies.wait_taken();
        comm.barrier();
        continue;
      }
      if (round > 0) std::this_thread::sleep_for(std::chrono::milliseconds(300));  // rank 1 sends all K meanwhile
      for (size_t n = 0; n < K; ++n) {
        if (round > 0) { EXPECT_TRUE(replies.ready_from(1)) << "reply " << n << " not in the ring"; }
        Reply got = replies.receive_from(1);
        EXPECT_EQ(got.header["frame"], int(round * K + n));
        EXPECT_EQ(got.payload, reply_of(1, int(round * K + n), 3000 + n).payload);
      }
      EXPECT_FALSE(replies.ready_from(1));
      comm.barrier();
    }
  });
}

// Ranks claiming a batch's frames at once take each frame exactly once, also the frames rank 0 adds while the
// batch runs (the others read their headers); rank 0 reads who took each, and a claim made after a batch is
// closed never takes a frame of the next one.
TEST(FrameBatch, ClaimsTakeEachFrameOnceAndStayInTheirBatch) {
  constexpr int P = 3;
  constexpr size_t kAdded = 3;  // frames rank 0 adds to each batch when it first runs dry
  const size_t sizes[] = {2, 7, 1, 40, 5, 3};
  std::mutex mu;
  std::vector<std::vector<int>> taken_by(std::size(sizes));  // per batch: who took each frame (the claimers' view)
  for (size_t b = 0; b < std::size(sizes); ++b) taken_by[b].assign(sizes[b] + kAdded, -1);
  auto added = [](size_t b, size_t i) { return "batch " + std::to_string(b) + " added " + std::to_string(i); };
  run_loopback(P, [&](Communicator& comm) {
    FrameClaims claims(comm);
    ASSERT_TRUE(claims.usable());
    for (size_t b = 0; b < std::size(sizes); ++b) {
      comm.barrier();  // as the batch's broadcast would
      claims.start(sizes[b]);
      bool added_yet = false;
      for (size_t k; (k = claims.claim()) != FrameClaims::kNone;) {
        if (k == FrameClaims::kRunDry) {
          ASSERT_EQ(comm.rank(), 0);
          if (!added_yet)
            for (size_t i = 0; i < kAdded; ++i) ASSERT_TRUE(claims.add(added(b, i)));
          else
            claims.close();
          added_yet = true;
          continue;
        }
        ASSERT_LT(k, sizes[b] + kAdded);
        if (k >= sizes[b]) { EXPECT_EQ(claims.header(k), added(b, k - sizes[b])); }
        std::lock_guard<std::mutex> lock(mu);
        EXPECT_EQ(taken_by[b][k], -1) << "frame " << k << " of batch " << b << " taken twice";
        taken_by[b][k] = comm.rank();
      }
      EXPECT_EQ(claims.claim(), FrameClaims::kNone);  // late claims find nothing, and take nothing of the next
      EXPECT_EQ(claims.frames(), sizes[b] + kAdded);
      comm.barrier();  // every rank has logged its frames
      if (comm.rank() == 0) {
        for (size_t k = 0; k < sizes[b] + kAdded; ++k)
          EXPECT_EQ(claims.claimed_by(k, true), taken_by[b][k]) << b << "/" << k;
      }
      claims.leave();
    }
  });
}

// A rank on another host (its host name differs) sends its replies through the communicator.
TEST(FrameBatch, RanksOnAnotherHostKeepToTheCommunicator) {
  run_loopback(3, [&](Communicator& loop) {
    OtherHostComm comm(loop, loop.rank() == 2);
    BatchReplies replies(comm, 1 << 16);
    for (int n = 0; n < 4; ++n) {
      comm.barrier();
      if (comm.rank() != 0) {
        replies.send_to_root(reply_of(comm.rank(), n, 20000));
        EXPECT_EQ(replies.shared_with(0), comm.rank() == 1);
        continue;
      }
      for (int q = 1; q < 3; ++q) {
        Reply got = replies.receive_from(q);
        EXPECT_EQ(got.header["frame"], n);
        EXPECT_EQ(got.payload, reply_of(q, n, 20000).payload);
      }
      EXPECT_TRUE(replies.shared_with(1));
      EXPECT_FALSE(replies.shared_with(2));
    }
  });
}

}  // namespace
}  // namespace sw
