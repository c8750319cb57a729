// bench_scaling_trace.cpp: the recording Communicator (see bench_scaling_trace.h).
#include "bench_scaling_trace.h"

#include <ctime>
#include <stdexcept>

namespace sw::bench {

double thread_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

TracingComm::TracingComm(Communicator& inner) : inner_(inner) { start(); }

void TracingComm::start() {
  events_.clear();
  mark_ = thread_cpu_seconds();
}

std::vector<TraceEvent> TracingComm::finish() {
  enter();
  return std::move(events_);
}

void TracingComm::enter() {
  TraceEvent e;
  e.kind = TraceEvent::compute;
  e.seconds = thread_cpu_seconds() - mark_;
  events_.push_back(e);
}

void TracingComm::leave() {
  bytes_sent_ = inner_.bytes_sent();
  mark_ = thread_cpu_seconds();
}

void TracingComm::send(const void* data, size_t n, int dst, int tag) {
  enter();
  inner_.send(data, n, dst, tag);
  TraceEvent e;
  e.kind = TraceEvent::send;
  e.peer = dst;
  e.tag = tag;
  e.bytes = n;
  events_.push_back(e);
  leave();
}

void TracingComm::recv(std::vector<uint8_t>& out, int src, int tag) {
  enter();
  inner_.recv(out, src, tag);
  TraceEvent e;
  e.kind = TraceEvent::recv;
  e.peer = src;
  e.tag = tag;
  e.bytes = out.size();
  events_.push_back(e);
  leave();
}

void TracingComm::sendrecv(const void* data, size_t n, int dst, int send_tag, std::vector<uint8_t>& out, int src,
                           int recv_tag) {
  enter();
  inner_.sendrecv(data, n, dst, send_tag, out, src, recv_tag);
  TraceEvent e;
  e.kind = TraceEvent::sendrecv;
  e.peer = dst;
  e.tag = send_tag;
  e.bytes = n;
  e.peer2 = src;
  e.bytes2 = out.size();
  events_.push_back(e);
  leave();
}

void TracingComm::gatherv(const void* data, size_t n, int root, std::vector<uint8_t>& recv,
                          std::vector<size_t>& counts) {
  enter();
  inner_.gatherv(data, n, root, recv, counts);
  TraceEvent e;
  e.kind = TraceEvent::gatherv;
  e.peer = root;
  if (rank() == root) e.from.assign(counts.begin(), counts.end()), e.from[root] = 0;
  else e.bytes = n;
  events_.push_back(e);
  leave();
}

// The compositors use none of the calls below; they are forwarded, and a trace
// that met one would be incomplete, so they refuse to be traced silently.
[[noreturn]] static void untraced(const char* what) {
  throw std::logic_error(std::string("TracingComm: ") + what + " is not traced (the compositors do not use it)");
}
void TracingComm::barrier() { untraced("barrier"); }
void TracingComm::broadcast(std::vector<uint8_t>&, int) { untraced("broadcast"); }
void TracingComm::broadcast_without_spinning(std::vector<uint8_t>&, int, int) { untraced("broadcast"); }
void TracingComm::alltoallv(const void*, const std::vector<size_t>&, std::vector<uint8_t>&, std::vector<size_t>&) {
  untraced("alltoallv");
}
void TracingComm::allreduce(double*, int, ReduceOp) { untraced("allreduce"); }
void TracingComm::allreduce(int64_t*, int, ReduceOp) { untraced("allreduce"); }
std::unique_ptr<Communicator> TracingComm::split(int, int) { untraced("split"); }

TraceTraffic traffic_of(const std::vector<TraceEvent>& events) {
  TraceTraffic t;
  for (const TraceEvent& e : events) {
    switch (e.kind) {
      case TraceEvent::compute: t.compute_seconds += e.seconds; break;
      case TraceEvent::send: t.bytes_sent += e.bytes, ++t.messages_sent; break;
      case TraceEvent::recv: t.bytes_received += e.bytes, ++t.messages_received; break;
      case TraceEvent::sendrecv:
        t.bytes_sent += e.bytes, ++t.messages_sent;
        t.bytes_received += e.bytes2, ++t.messages_received;
        break;
      case TraceEvent::gatherv:
        // Open MPI's linear Gatherv: a rank with nothing to send sends no message.
        if (e.bytes > 0) t.bytes_sent += e.bytes, ++t.messages_sent;
        for (uint64_t b : e.from)
          if (b > 0) t.bytes_received += b, ++t.messages_received;
        break;
    }
  }
  return t;
}

}  // namespace sw::bench
