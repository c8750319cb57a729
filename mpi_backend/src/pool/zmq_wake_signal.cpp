// zmq_wake_signal.cpp: the ZeroMQ PUB/SUB wake-up channel of an idle pool, and its collective set-up.
#include "pool/zmq_wake_signal.h"

#include <chrono>
#include <cstring>
#include <thread>
#include <unistd.h>

namespace sw {

namespace {
constexpr char kIpcScheme[] = "ipc://";  // endpoint prefix before the socket file's path
}

ZmqWakeSignal::ZmqWakeSignal(zmq::context_t& context, const std::string& endpoint, bool publisher)
    : socket_(context, publisher ? zmq::socket_type::pub : zmq::socket_type::sub),
      endpoint_(endpoint),
      publisher_(publisher) {
  if (publisher_) {
    socket_.set(zmq::sockopt::linger, 0);
    socket_.bind(endpoint_);
  } else {
    socket_.set(zmq::sockopt::subscribe, "");
    socket_.connect(endpoint_);
  }
}

ZmqWakeSignal::~ZmqWakeSignal() {
  if (publisher_ && endpoint_.rfind(kIpcScheme, 0) == 0) ::unlink(endpoint_.c_str() + std::strlen(kIpcScheme));
}

void ZmqWakeSignal::wake() { socket_.send(zmq::str_buffer("w"), zmq::send_flags::none); }

void ZmqWakeSignal::wait() {
  zmq::message_t m;
  while (!socket_.recv(m, zmq::recv_flags::none)) {
  }
}

std::unique_ptr<WakeSignal> make_zmq_wake_signal(Communicator& comm, zmq::context_t& context) {
  if (comm.size() == 1 || !comm.same_host()) return nullptr;
  const bool root = comm.rank() == 0;
  std::string endpoint;  // rank 0's, unique per pool
  if (root) endpoint = "ipc:///tmp/shearwater-wake-" + std::to_string(::getpid()) + ".sock";
  std::vector<uint8_t> wire(endpoint.begin(), endpoint.end());
  comm.broadcast(wire, 0);
  endpoint.assign(wire.begin(), wire.end());
  // Rank 0 binds the PUB first; the others connect their SUBs after the barrier.
  std::unique_ptr<WakeSignal> signal;
  if (root) signal = std::make_unique<ZmqWakeSignal>(context, endpoint, true);
  comm.barrier();
  if (!root) signal = std::make_unique<ZmqWakeSignal>(context, endpoint, false);
  // A PUB drops messages to subscribers still joining: give the subscriptions
  // time to reach rank 0 before the first request (start-up only).
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  comm.barrier();
  return signal;
}

}  // namespace sw
