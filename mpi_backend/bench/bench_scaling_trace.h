// bench_scaling_trace.h: a Communicator that forwards to another and records every message and the
// computation between them, so a compositing run on loopback threads can be replayed on a network model.
//
// The compositors (composite/) only call send, recv, sendrecv and gatherv; each call becomes one
// trace event, and the thread CPU time this rank spent since its previous call becomes a compute
// event in front of it (thread CPU time: the ranks are loopback threads sharing two cores with other
// engineers' jobs, so wall time would measure the scheduler; time spent waiting inside a call is not
// computation and is left to the model). What MPI really puts on the wire (mpi_comm.cpp) is
// recorded, not what a call is asked to do: gatherv is an Allgather of the 8-byte counts followed by
// a Gatherv in which ranks with nothing to send send no message (Open MPI's linear Gatherv skips
// zero counts). scripts/scaling_report.py replays the events with a start-up time and a per-byte time.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "comm/communicator.h"

namespace sw::bench {

// TraceEvent Definition: one step of one rank.
struct TraceEvent {
  enum Kind : char {
    compute = 'c',   // local work: seconds of thread CPU time
    send = 's',      // point-to-point send of `bytes` to `peer`
    recv = 'r',      // point-to-point receive of `bytes` from `peer`
    sendrecv = 'x',  // send `bytes` to `peer` and receive `bytes2` from `peer2` at once
    gatherv = 'g',   // collective gather to `peer` (the root); `bytes` sent by this rank (root: 0),
                     // the root's `from` lists the senders' bytes per rank
  };
  Kind kind = compute;
  double seconds = 0;         // compute only
  int peer = -1, peer2 = -1;  // destination / source rank (gatherv: the root)
  int tag = 0;                // user tag of point-to-point messages
  uint64_t bytes = 0, bytes2 = 0;
  std::vector<uint64_t> from; // gatherv at the root: bytes received from each rank (0 for itself)
};

// Thread CPU time of the calling thread, seconds.
double thread_cpu_seconds();

// TracingComm Definition: forwards to `inner`, records this rank's events.
class TracingComm final : public Communicator {
 public:
  explicit TracingComm(Communicator& inner);

  int rank() const override { return inner_.rank(); }
  int size() const override { return inner_.size(); }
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
  using Communicator::allreduce;
  std::unique_ptr<Communicator> split(int color, int key) override;
  std::string host_name() const override { return inner_.host_name(); }

  // Starts a new trace (drops the events so far) and the compute clock.
  void start();
  // Closes the trace with the compute since the last call and returns it.
  std::vector<TraceEvent> finish();

 private:
  void enter();  // records the compute since the last call
  void leave();  // restarts the compute clock, syncs bytes_sent_

  Communicator& inner_;
  std::vector<TraceEvent> events_;
  double mark_ = 0;  // thread CPU time at the end of the last call
};

// Payload bytes and messages of one rank in a trace (the JSON's per-rank traffic). gatherv's
// count exchange (an Allgather of 8 bytes per rank) is neither: the model adds it per gatherv.
struct TraceTraffic {
  uint64_t bytes_sent = 0, bytes_received = 0;
  int messages_sent = 0, messages_received = 0;
  double compute_seconds = 0;
};
TraceTraffic traffic_of(const std::vector<TraceEvent>& events);

}  // namespace sw::bench
