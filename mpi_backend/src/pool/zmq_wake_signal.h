// zmq_wake_signal.h: the pool's wake-up signal: rank 0 publishes one byte, the idle ranks sleep in a SUB socket.
//
// An idle rank blocked in a ZeroMQ receive uses no CPU, unlike one inside an
// Open MPI collective (comm/idle_wait.h). The channel is a Unix socket, so it
// needs every rank on one host; elsewhere the communicator's polling wait is
// the fallback.
#pragma once

#include <memory>
#include <string>
#include <zmq.hpp>

#include "comm/communicator.h"

namespace sw {

// ZmqWakeSignal Definition: PUB on the root, SUB on every other rank.
class ZmqWakeSignal final : public WakeSignal {
 public:
  ZmqWakeSignal(zmq::context_t& context, const std::string& endpoint, bool publisher);  // binds or connects
  ~ZmqWakeSignal() override;  // the publisher removes the socket file
  void wake() override;
  void wait() override;

 private:
  zmq::socket_t socket_;  // PUB (root) or SUB subscribed to everything
  std::string endpoint_;  // ipc://PATH
  bool publisher_;        // true on the root
};

// Collective. A wake-up signal on ipc:///tmp/shearwater-wake-PID.sock (PID of
// rank 0) when P > 1 and every rank shares rank 0's host; null otherwise.
// Returns once every subscription has had time to reach rank 0.
std::unique_ptr<WakeSignal> make_zmq_wake_signal(Communicator& comm, zmq::context_t& context);

}  // namespace sw
