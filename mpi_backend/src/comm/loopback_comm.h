// loopback_comm.h: P ranks as threads of one process, for tests and for running any algorithm without MPI.
//
// The ranks share one mailbox: a queue of byte messages per (communicator id,
// source, destination, tag) under one mutex and condition variable. Sends are
// buffered (they never block); receives wait for their message. Collectives
// are built from the same messages on reserved negative tags, so they never
// match a user message. If one rank throws, run_loopback aborts the mailbox:
// every rank blocked in a receive throws too, and the first exception is
// rethrown to the caller.
#pragma once

#include <functional>
#include <memory>

#include "comm/communicator.h"

namespace sw {

struct LoopbackMailbox;  // loopback_comm.cpp

// LoopbackComm Definition: one rank's handle on a shared mailbox.
class LoopbackComm final : public Communicator {
 public:
  LoopbackComm(std::shared_ptr<LoopbackMailbox> box, int id, int rank, int size);
  ~LoopbackComm() override;

  int rank() const override { return rank_; }
  int size() const override { return size_; }
  void barrier() override;
  void broadcast(std::vector<uint8_t>& bytes, int root) override;
  void broadcast_without_spinning(std::vector<uint8_t>& bytes, int root, int poll_us) override;
  void gatherv(const void* data, size_t n, int root, std::vector<uint8_t>& recv, std::vector<size_t>& counts) override;
  void alltoallv(const void* send, const std::vector<size_t>& send_counts, std::vector<uint8_t>& recv,
                 std::vector<size_t>& recv_counts) override;
  void send(const void* data, size_t n, int dst, int tag) override;
  void recv(std::vector<uint8_t>& out, int src, int tag) override;
  void sendrecv(const void* data, size_t n, int dst, int send_tag, std::vector<uint8_t>& out, int src,
                int recv_tag) override;
  void allreduce(double* values, int n, ReduceOp op) override;
  void allreduce(int64_t* values, int n, ReduceOp op) override;
  using Communicator::allreduce;  // the single-value forms
  std::unique_ptr<Communicator> split(int color, int key) override;
  std::string host_name() const override;  // this machine's: every rank is a thread of this process

 private:
  void post(const void* data, size_t n, int dst, int tag);  // enqueue without counting bytes
  void take(std::vector<uint8_t>& out, int src, int tag);   // dequeue (blocks)
  template <class T>
  void reduce_impl(T* values, int n, ReduceOp op);

  std::shared_ptr<LoopbackMailbox> box_;  // shared by every rank of every communicator of one run
  int id_;                                // communicator id inside the mailbox (world = 0)
  int rank_, size_;                       // this rank, ranks
  std::vector<uint8_t> scratch_;          // collective staging, reused
};

// Runs body(comm) on P threads, one LoopbackComm each (ranks 0..P-1), and
// waits for all. Rethrows the first exception any rank threw.
void run_loopback(int P, const std::function<void(Communicator&)>& body);

}  // namespace sw
