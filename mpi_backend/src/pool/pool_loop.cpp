// pool_loop.cpp: the serve loop: rank 0 screens each request, the pool handles it together.
#include "pool/pool_loop.h"

#include <chrono>
#include <stdexcept>

namespace sw {

std::optional<nlohmann::json> immediate_reply(const std::string& header, int ranks) {
  Request r;
  try {
    r = parse_request(header, ranks);
  } catch (const ProtocolError&) {
    return std::nullopt;  // the serve loop answers it with the error
  }
  if (r.type != RequestType::ping) return std::nullopt;
  nlohmann::json h = ok_reply(r.id, r.type);
  h["ranks"] = ranks;
  return h;
}

namespace {

// Rank 0: blocks until a request the whole pool must handle and returns its
// header; answers pings and refused requests on the way.
std::string next_pool_request(Communicator& comm, RequestSource& source, const PoolOptions& opt, Envelope& from) {
  while (true) {
    std::string header;  // the request as received
    source.receive(header, from);
    if (std::optional<nlohmann::json> h = immediate_reply(header, comm.size())) {
      source.reply(from, *h, {});
      continue;
    }
    try {
      Request r = parse_request(header, comm.size());
      if (opt.catalog && (r.type == RequestType::render || r.type == RequestType::load)) opt.catalog->resolve(r.dataset);
      return header;
    } catch (const ProtocolError& e) {
      source.reply(from, error_reply(request_id_of(header), e), {});
    }
  }
}

}  // namespace

void serve_requests(Communicator& comm, const RequestHandler& handle, RequestSource* source, const PoolOptions& opt) {
  const bool root = comm.rank() == 0;
  if (root && !source) throw std::invalid_argument("serve_requests: rank 0 needs a request source");
  std::vector<uint8_t> wire;  // the screened header, broadcast from rank 0
  while (true) {
    Envelope from;  // rank 0: who asked
    std::chrono::steady_clock::time_point received;
    if (root) {
      const std::string header = next_pool_request(comm, *source, opt, from);
      received = std::chrono::steady_clock::now();
      wire.assign(header.begin(), header.end());
    }
    comm.broadcast_idle(wire, 0, opt.idle);
    const Request r = parse_request(std::string(wire.begin(), wire.end()), comm.size());  // valid: rank 0 checked it
    Reply reply = handle(r);
    if (root) {
      // The whole request in the pool as rank 0 saw it, screening, broadcast and parsing
      // included: what the server's round trip adds on top of it is the transport.
      if (reply.header.contains("timings_ms"))
        reply.header["timings_ms"]["pool"] =
            std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - received).count();
      source->reply(from, reply.header, reply.payload);
    }
    if (r.type == RequestType::shutdown) return;
  }
}

}  // namespace sw
