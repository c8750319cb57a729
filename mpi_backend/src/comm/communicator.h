// communicator.h: the message-passing interface every parallel algorithm is written against.
//
// MPI stays at the edge (IceT's IceTCommunicator): the compositors and tests
// see only this interface; comm/mpi_comm.cpp is the one file that calls MPI,
// comm/loopback_comm.cpp runs P ranks as threads of one process. Every
// algorithm runs unchanged on both.
//
// Conventions shared by the implementations:
//   - messages are bytes; a receive resizes the caller's vector (its capacity
//     is reused, so a steady frame loop does not allocate);
//   - point-to-point tags are user tags in [0, kMaxUserTag]; messages with the
//     same (source, destination, tag) arrive in the order they were sent;
//   - collectives are called by every rank of the communicator in the same order;
//   - bytes_sent() counts the payload bytes this rank handed over for delivery
//     to other ranks (its own contribution to itself never counts): send and
//     sendrecv n; gatherv n on a non-root; alltoallv the blocks for other ranks;
//     the broadcasts n * (P - 1) on the root; allreduce 8 n when P > 1. Counts
//     exchanged internally (sizes before a gatherv) are not payload.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "comm/idle_wait.h"

namespace sw {

constexpr int kMaxUserTag = 32767;  // the smallest tag upper bound the MPI standard allows

enum class ReduceOp { min, max, sum };

// Communicator Interface
class Communicator {
 public:
  virtual ~Communicator() = default;

  virtual int rank() const = 0;  // this rank, 0..size()-1
  virtual int size() const = 0;  // ranks in the communicator

  virtual void barrier() = 0;
  // The root's `bytes` replace every other rank's (resized to the root's size).
  virtual void broadcast(std::vector<uint8_t>& bytes, int root) = 0;
  // broadcast whose other ranks wait for the root without spinning (see
  // broadcast_idle): MPI tests a nonblocking broadcast every poll_us
  // microseconds; loopback sleeps on its condition variable.
  virtual void broadcast_without_spinning(std::vector<uint8_t>& bytes, int root, int poll_us) = 0;
  // Every rank contributes [data, data + n). On the root, `recv` receives the
  // contributions back to back in rank order and `counts[r]` their sizes;
  // elsewhere both are cleared.
  virtual void gatherv(const void* data, size_t n, int root, std::vector<uint8_t>& recv,
                       std::vector<size_t>& counts) = 0;
  // `send` holds size() blocks back to back, send_counts[d] bytes for rank d.
  // `recv` receives the blocks sent to this rank in source order, recv_counts[s] bytes from s.
  virtual void alltoallv(const void* send, const std::vector<size_t>& send_counts, std::vector<uint8_t>& recv,
                         std::vector<size_t>& recv_counts) = 0;
  // Point to point. A send may complete before the matching receive is posted
  // (loopback always buffers); do not rely on that for large messages under
  // MPI: pair sends and receives, or use sendrecv.
  virtual void send(const void* data, size_t n, int dst, int tag) = 0;
  // Receives the next message from src with tag; `out` is resized to its size.
  virtual void recv(std::vector<uint8_t>& out, int src, int tag) = 0;
  // Sends to dst and receives from src at once (no deadlock when pairs exchange).
  virtual void sendrecv(const void* data, size_t n, int dst, int send_tag, std::vector<uint8_t>& out, int src,
                        int recv_tag) = 0;
  // Element-wise reduction of values[0..n) over all ranks, result on every rank.
  virtual void allreduce(double* values, int n, ReduceOp op) = 0;
  virtual void allreduce(int64_t* values, int n, ReduceOp op) = 0;
  // Sub-communicator of the ranks with the same color, ordered by (key, rank).
  // Collective over this communicator.
  virtual std::unique_ptr<Communicator> split(int color, int key) = 0;
  // Name of the host this rank runs on (not collective).
  virtual std::string host_name() const = 0;

  // Communicator Public Methods
  uint64_t bytes_sent() const { return bytes_sent_; }  // payload bytes sent so far (see above)
  double allreduce(double v, ReduceOp op) {
    allreduce(&v, 1, op);
    return v;
  }
  int64_t allreduce(int64_t v, ReduceOp op) {
    allreduce(&v, 1, op);
    return v;
  }
  // broadcast for a root that may be idle for a long time first (the pool
  // waiting for its next request): the other ranks wait without burning CPU
  // (comm/idle_wait.h). With a wake signal they block on it, and the plain
  // broadcast that follows finds every rank already in it, so MPI's busy-poll
  // lasts microseconds; without one, broadcast_without_spinning.
  void broadcast_idle(std::vector<uint8_t>& bytes, int root, const IdleWait& idle) {
    if (!idle.wake) return broadcast_without_spinning(bytes, root, idle.poll_us);
    if (rank() == root) idle.wake->wake();
    else idle.wake->wait();
    broadcast(bytes, root);
  }
  // Collective: true on every rank when every rank runs on rank 0's host
  // (what a node-local channel such as a Unix socket needs).
  bool same_host() {
    const std::string mine = host_name();
    std::vector<uint8_t> root(mine.begin(), mine.end());  // rank 0's name, after the broadcast
    broadcast(root, 0);
    const int64_t same = std::string(root.begin(), root.end()) == mine;
    return allreduce(same, ReduceOp::min) != 0;
  }

 protected:
  uint64_t bytes_sent_ = 0;  // payload bytes this rank sent to other ranks
};

}  // namespace sw
