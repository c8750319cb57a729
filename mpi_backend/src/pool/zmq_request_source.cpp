// zmq_request_source.cpp: requests and replies over a ZeroMQ ROUTER socket served by its own thread.
#include "pool/zmq_request_source.h"

#include <atomic>
#include <cstdio>
#include <string_view>
#include <zmq_addon.hpp>

#include "pool/pool_loop.h"
#include "render/frame_buffers.h"
#include "protocol/protocol.h"

namespace sw {

namespace {

std::atomic<int> pair_count{0};  // distinct inproc names when a process makes more than one source

// A message of the PAIR made of one empty frame: the main thread is done (after its last reply).
bool is_stop(const std::vector<zmq::message_t>& frames) { return frames.size() == 1 && frames[0].size() == 0; }

// Where the routing envelope ends: the index of the empty delimiter frame, or frames.size().
size_t delimiter(const std::vector<zmq::message_t>& frames) {
  size_t d = 0;
  while (d < frames.size() && frames[d].size() != 0) ++d;
  return d;
}

// Whether a header may be a ping, without parsing it: a ping's text holds "ping", or an escape
// that could spell it. Anything else goes to the main thread unparsed (a ping that slips through
// is answered there, in turn): parsing every render header here cost 50-100 us per request.
bool may_be_ping(const zmq::message_t& header) {
  const std::string_view h(static_cast<const char*>(header.data()), header.size());
  return h.find("ping") != std::string_view::npos || h.find('\\') != std::string_view::npos;
}

void send_all(zmq::socket_t& socket, std::vector<zmq::message_t>& frames) {
  for (size_t n = 0; n < frames.size(); ++n)
    socket.send(frames[n], n + 1 < frames.size() ? zmq::send_flags::sndmore : zmq::send_flags::none);
}

// Answers a message that is no request the main thread should see: a framing error (answered, never dropped) or
// a ping (with the reply ring's offer, if any). With `pings_only` (the ping endpoint), anything else is refused.
// Returns whether it answered; `frames` is then used up.
bool answer_out_of_turn(zmq::socket_t& socket, std::vector<zmq::message_t>& frames, int ranks, const ReplyRing* ring,
                        bool pings_only) {
  const size_t d = delimiter(frames);
  std::string refusal = framing_error(frames.size(), d);
  if (refusal.empty()) {
    if (may_be_ping(frames[d + 1])) {
      if (std::optional<nlohmann::json> h = immediate_reply(frames[d + 1].to_string(), ranks)) {
        if (ring) (*h)["reply_ring"] = ring->offer();  // immutable: safe to read on any thread
        frames.resize(d + 1);  // the envelope, then the answer
        frames.emplace_back(h->dump());
        send_all(socket, frames);
        return true;
      }
    }
    if (!pings_only) return false;
    refusal = "this endpoint answers pings only (requests go to the pool's endpoint)";
  }
  const std::string header = d + 1 < frames.size() ? frames[d + 1].to_string() : std::string();
  frames.resize(d < frames.size() ? d + 1 : 1);  // the envelope (without a delimiter: the identity)
  frames.emplace_back(error_reply(request_id_of(header), ProtocolError("invalid_request", "", refusal)).dump());
  send_all(socket, frames);
  return true;
}

}  // namespace

ZmqRequestSource::ZmqRequestSource(zmq::context_t& context, const std::string& endpoint, int ranks,
                                   const std::optional<CurveKeys>& curve, WakeSignal* early, ReplyRing* ring,
                                   const std::string& ping_endpoint)
    : context_(context), ranks_(ranks), early_(early), ring_(ring), curve_(curve), direct_(!ping_endpoint.empty()),
      router_(context, zmq::socket_type::router), thread_end_(context, zmq::socket_type::pair),
      main_end_(context, zmq::socket_type::pair) {
  router_.set(zmq::sockopt::linger, 0);  // a reply to a client that left must not hold up exit
  if (direct_) {
    ping_router_ = zmq::socket_t(context, zmq::socket_type::router);
    ping_router_.set(zmq::sockopt::linger, 0);
  }
  if (curve_) {
    if (!zmq_has("curve")) throw std::runtime_error("this libzmq has no CURVE support (needed for --curve)");
    // ZAP requests go to inproc://zeromq.zap.01 of the same context; the handler must be bound first.
    zap_ = zmq::socket_t(context, zmq::socket_type::rep);
    zap_.set(zmq::sockopt::linger, 0);
    zap_.bind("inproc://zeromq.zap.01");
    router_.set(zmq::sockopt::curve_server, true);
    router_.set(zmq::sockopt::curve_secretkey, curve_->server_secret);
    router_.set(zmq::sockopt::zap_domain, "shearwater");
    if (direct_) {  // the same identity and the same one admitted client on the ping endpoint
      ping_router_.set(zmq::sockopt::curve_server, true);
      ping_router_.set(zmq::sockopt::curve_secretkey, curve_->server_secret);
      ping_router_.set(zmq::sockopt::zap_domain, "shearwater");
    }
  }
  router_.bind(endpoint);
  if (direct_) ping_router_.bind(ping_endpoint);
  const std::string pair = "inproc://swpool-requests-" + std::to_string(pair_count++);
  thread_end_.bind(pair);
  main_end_.connect(pair);
  thread_ = std::thread([this] { run(); });
}

ZmqRequestSource::~ZmqRequestSource() {
  try {
    main_end_.send(zmq::message_t(), zmq::send_flags::none);  // after every reply: PAIR keeps the order
  } catch (const zmq::error_t&) {
  }
  if (thread_.joinable()) thread_.join();
}

void ZmqRequestSource::run() {
  zmq::socket_t& clients = direct_ ? ping_router_ : router_;  // the socket this thread serves
  std::vector<zmq::pollitem_t> items = {{clients.handle(), 0, ZMQ_POLLIN, 0},
                                        {thread_end_.handle(), 0, ZMQ_POLLIN, 0}};
  if (curve_) items.push_back({zap_.handle(), 0, ZMQ_POLLIN, 0});
  try {
    while (true) {
      zmq::poll(items.data(), items.size(), std::chrono::milliseconds(-1));
      if (items[1].revents & ZMQ_POLLIN) {  // a reply from the main thread, or its stop (direct mode: only that)
        std::vector<zmq::message_t> frames;
        (void)zmq::recv_multipart(thread_end_, std::back_inserter(frames));
        if (is_stop(frames)) return;
        send_all(router_, frames);
      }
      if (items[0].revents & ZMQ_POLLIN) {  // a client's request
        std::vector<zmq::message_t> frames;
        if (!zmq::recv_multipart(clients, std::back_inserter(frames), zmq::recv_flags::dontwait)) continue;
        if (answer_out_of_turn(clients, frames, ranks_, direct_ ? nullptr : ring_, direct_)) continue;
        // Before the hand-over (the other ranks have further to come), and only to a main thread that waits.
        if (early_ && receiving_.load(std::memory_order_acquire)) early_->wake_early();
        send_all(thread_end_, frames);
      }
      if (curve_ && (items[2].revents & ZMQ_POLLIN)) answer_zap();
    }
  } catch (const zmq::error_t& e) {
    std::fprintf(stderr, "swpool: client socket thread stopped: %s\n", e.what());
  }
}

// ZAP (ZeroMQ RFC 27): [version, request id, domain, address, identity, mechanism, client key] in,
// [version, request id, status code, status text, user id, metadata] out.
void ZmqRequestSource::answer_zap() {
  std::vector<zmq::message_t> req;
  if (!zmq::recv_multipart(zap_, std::back_inserter(req), zmq::recv_flags::dontwait)) return;
  bool admit = false;
  if (req.size() >= 7 && req[5].to_string() == "CURVE" && req[6].size() == 32) {
    char z85[41] = {};
    zmq_z85_encode(z85, static_cast<const uint8_t*>(req[6].data()), 32);
    admit = curve_->client_public == z85;
  }
  std::vector<zmq::message_t> rep;
  rep.emplace_back(std::string("1.0"));
  rep.emplace_back(req.size() > 1 ? req[1].to_string() : std::string());
  rep.emplace_back(std::string(admit ? "200" : "400"));
  rep.emplace_back(std::string(admit ? "OK" : "unknown client key"));
  rep.emplace_back(std::string());
  rep.emplace_back(std::string());
  if (!admit) std::fprintf(stderr, "swpool: refused a client whose CURVE key is not the server's\n");
  send_all(zap_, rep);
}

namespace {

// A request as the socket thread forwards it: [routing frames..., empty, header].
void unpack(const std::vector<zmq::message_t>& frames, std::string& header, Envelope& from) {
  const size_t d = delimiter(frames);
  from.routing.clear();
  for (size_t n = 0; n <= d; ++n) from.routing.push_back(frames[n].to_string());
  header = frames[d + 1].to_string();
}

}  // namespace

bool ZmqRequestSource::take_direct(std::vector<zmq::message_t>& frames, std::string& header, Envelope& from) {
  if (answer_out_of_turn(router_, frames, ranks_, ring_, false)) return false;
  unpack(frames, header, from);
  return true;
}

void ZmqRequestSource::receive(std::string& header, Envelope& from) {
  std::vector<zmq::message_t> frames;
  if (direct_) {
    while (true) {
      frames.clear();
      if (zmq::recv_multipart(router_, std::back_inserter(frames), zmq::recv_flags::dontwait)) {
        if (take_direct(frames, header, from)) return;  // arrived while the main thread was busy: no early wake-up
        continue;
      }
      receiving_.store(true, std::memory_order_release);
      frames.clear();
      while (frames.empty()) (void)zmq::recv_multipart(router_, std::back_inserter(frames));
      receiving_.store(false, std::memory_order_release);
      if (answer_out_of_turn(router_, frames, ranks_, ring_, false)) continue;  // a ping or a refusal, answered
      // A request waited for: the other ranks wake while this thread screens it.
      if (early_) early_->wake_early();
      unpack(frames, header, from);
      return;
    }
  }
  receiving_.store(true, std::memory_order_release);
  while (frames.empty()) (void)zmq::recv_multipart(main_end_, std::back_inserter(frames));
  receiving_.store(false, std::memory_order_release);
  unpack(frames, header, from);
}

bool ZmqRequestSource::try_receive(std::string& header, Envelope& from) {
  std::vector<zmq::message_t> frames;
  if (direct_) {
    while (true) {
      frames.clear();
      if (!zmq::recv_multipart(router_, std::back_inserter(frames), zmq::recv_flags::dontwait)) return false;
      if (take_direct(frames, header, from)) return true;
    }
  }
  if (!zmq::recv_multipart(main_end_, std::back_inserter(frames), zmq::recv_flags::dontwait)) return false;
  unpack(frames, header, from);
  return true;
}

void ZmqRequestSource::reply(const Envelope& to, const nlohmann::json& header, std::vector<unsigned char>&& payload) {
  zmq::socket_t& out = direct_ ? router_ : main_end_;  // direct: straight to the client; else via the socket thread
  for (const std::string& frame : to.routing) out.send(zmq::buffer(frame), zmq::send_flags::sndmore);
  std::string h = header.dump();
  if (ring_ && !payload.empty() && !to.routing.empty() && !h.empty() && h.back() == '}') {
    if (std::optional<RingRef> at = ring_->write(to.routing.front(), payload.data(), payload.size())) {
      h.pop_back();  // the header's object, with `ring` as its last field (no copy of the json)
      h += (h.size() > 1 ? ",\"ring\":" : "\"ring\":") + at->to_json().dump() + "}";
      out.send(zmq::buffer(h), zmq::send_flags::none);
      give_back_frame_buffer(std::move(payload));  // the next frame's image buffer, at once
      return;
    }
  }
  const bool more = !payload.empty();
  out.send(zmq::buffer(h), more ? zmq::send_flags::sndmore : zmq::send_flags::none);
  if (!more) return;
  // Zero copy: a 512x512 RGBA frame is 1 MiB, and copying it into a message cost a
  // malloc and a memcpy per frame on rank 0's critical path. The inproc PAIR hands the
  // message itself to the socket thread; the I/O thread gives the vector back once sent
  // (render/frame_buffers.h), and the next frame's image is assembled in it.
  auto* owned = new std::vector<unsigned char>(std::move(payload));
  zmq::message_t frame(owned->data(), owned->size(),
                       [](void*, void* hint) {
                         auto* v = static_cast<std::vector<unsigned char>*>(hint);
                         give_back_frame_buffer(std::move(*v));  // the next frame's image buffer
                         delete v;
                       },
                       owned);
  out.send(frame, zmq::send_flags::none);
}

}  // namespace sw
