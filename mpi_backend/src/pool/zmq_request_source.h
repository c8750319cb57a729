// zmq_request_source.h: rank 0's client socket: a ZeroMQ ROUTER bound to the pool's endpoint, on its own thread.
//
// The ROUTER lives on a thread of its own (ZeroMQ sockets belong to one thread),
// so that rank 0 answers pings while its main thread is inside the engine on a
// long render or load: the server's heartbeat then tells a busy pool from a dead
// one (settings.heartbeat_timeout_s, /health). Every other request goes to the
// main thread over an inproc PAIR, and its reply comes back the same way, in order.
//
// Across hosts the endpoint is tcp:// and may be CURVE-encrypted: rank 0 is the
// CURVE server with the secret key it is given, and a ZAP handler on the same
// thread admits only the one client public key it is given (the server's).
//
// With a ping endpoint (direct mode), the main thread owns the clients' ROUTER itself: a request reaches it
// and its reply leaves it with no hop through the socket thread and the PAIR (on this 2-vCPU host that hop
// was about 20 us in and 40-50 us out per request). The socket thread then serves a ROUTER of its own on the
// ping endpoint, which answers pings (and refuses anything else) while the main thread renders; pings on the
// clients' endpoint are answered by the main thread, in turn. The server's heartbeat connects to the ping endpoint.
//
// With a reply ring (pool/reply_ring.h), the socket thread offers it in its ping replies
// (`reply_ring`), and the main thread writes the payload of a reply to an attached client
// into a slot: the header then says where (`ring`) and travels alone.
#pragma once

#include <atomic>
#include <optional>
#include <string>
#include <thread>
#include <zmq.hpp>

#include "comm/idle_wait.h"
#include "pool/reply_ring.h"
#include "pool/request_source.h"

namespace sw {

// CurveKeys Definition: rank 0's CURVE identity and the one client it admits (Z85 text, 40 characters each).
struct CurveKeys {
  std::string server_secret;  // rank 0's secret key
  std::string client_public;  // the server's (ZeroMQ client's) public key; any other key is refused
};

// ZmqRequestSource Definition: [routing frames..., empty, header] in, [routing frames..., empty, header, payload?] out.
class ZmqRequestSource final : public RequestSource {
 public:
  // Binds `endpoint` (on the calling thread, so a bind error throws here) and starts the socket thread,
  // which answers pings itself (pool_loop.h immediate_reply) for a pool of `ranks` ranks. With `early`
  // (the serve loop's wake-up signal), the socket thread wakes the other ranks as it hands on a request
  // that the main thread waits for in receive() (WakeSignal::wake_early): they wake while the main thread
  // receives and screens it. A request that arrives while the main thread is busy (rendering, answering)
  // raises nothing: the other ranks would only spin until the main thread came round to it (the wake
  // signal's ready-spin: 7% of rank 1's CPU at 8 clients), and they wake with its broadcast. With `ring`
  // (which must outlive the source), replies to the clients attached to it carry their payload there.
  ZmqRequestSource(zmq::context_t& context, const std::string& endpoint, int ranks,
                   const std::optional<CurveKeys>& curve = std::nullopt, WakeSignal* early = nullptr,
                   ReplyRing* ring = nullptr, const std::string& ping_endpoint = "");
  ~ZmqRequestSource() override;  // flushes the replies sent so far, stops the thread
  void receive(std::string& header, Envelope& from) override;
  // Whether the main thread is blocked in receive() now (what the socket thread asks before an early wake-up).
  bool waiting_in_receive() const { return receiving_.load(std::memory_order_acquire); }
  // A request the socket thread has handed over already, without waiting (the serve loop batches with it).
  bool try_receive(std::string& header, Envelope& from) override;
  // The payload goes into the reply ring when the client is attached to it and it fits; else it travels as its
  // own ZeroMQ frame: the message owns the vector until the I/O thread has sent it.
  void reply(const Envelope& to, const nlohmann::json& header, std::vector<unsigned char>&& payload) override;

 private:
  void run();                           // the socket thread
  void answer_zap();                    // one ZAP request: admit the client key or refuse
  // Direct mode, main thread: one message from the clients' ROUTER. Answers a framing error or a ping itself
  // (false), or hands on a request (true).
  bool take_direct(std::vector<zmq::message_t>& frames, std::string& header, Envelope& from);

  zmq::context_t& context_;
  int ranks_;                           // pool size, for ping replies
  WakeSignal* early_;                   // raised as a request goes to a waiting main thread (null: none)
  std::atomic<bool> receiving_{false};  // the main thread is blocked in receive()
  ReplyRing* ring_;                     // main thread: reply payloads to attached clients (null: none)
  std::optional<CurveKeys> curve_;      // set: tcp with CURVE
  bool direct_;                         // a ping endpoint was given: the main thread owns router_
  zmq::socket_t router_;                // the clients (socket thread; direct mode: main thread)
  zmq::socket_t ping_router_;           // direct mode, socket thread: the ping endpoint
  zmq::socket_t zap_;                   // socket thread: ZAP handler (CURVE only)
  zmq::socket_t thread_end_;            // socket thread's end of the PAIR
  zmq::socket_t main_end_;              // main thread's end of the PAIR
  std::thread thread_;
};

}  // namespace sw
