// pool_loop.cpp: swpool's edge: ZeroMQ on rank 0, the idle-friendly request broadcast, the serve loop.
//
// Idle cost: Open MPI's blocking collectives busy-poll (STACK-NOTES: three
// idle ranks in MPI_Bcast used both cores). Ranks other than 0 therefore wait
// for the next request in MPI_Ibcast + MPI_Test with a short sleep between
// tests; rank 0 blocks in zmq_poll (no CPU) and joins the broadcast only when
// a request has arrived, so an idle pool costs a few percent of one core and
// the first request after idling pays at most one sleep period.
#include "pool/pool_loop.h"

#include <mpi.h>

#include <chrono>
#include <cstdio>
#include <thread>
#include <zmq.hpp>
#include <zmq_addon.hpp>

#include "engine/engine.h"

namespace sw {

namespace {

// Broadcast of one request header from rank 0; waits without spinning.
std::string broadcast_header(const std::string& header, int idle_sleep_us) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  uint64_t length = header.size();
  MPI_Request req;
  MPI_Ibcast(&length, 1, MPI_UINT64_T, 0, MPI_COMM_WORLD, &req);
  int done = 0;
  while (true) {
    MPI_Test(&req, &done, MPI_STATUS_IGNORE);
    if (done) break;
    std::this_thread::sleep_for(std::chrono::microseconds(idle_sleep_us));
  }
  std::string out = rank == 0 ? header : std::string(length, '\0');
  if (length) MPI_Bcast(out.data(), static_cast<int>(length), MPI_CHAR, 0, MPI_COMM_WORLD);
  return out;
}

// Routing envelope of a ROUTER message: identity frames up to the empty delimiter.
struct Envelope {
  std::vector<zmq::message_t> routing;  // identity (and any proxies'), then the empty frame
};

void send_reply(zmq::socket_t& sock, Envelope& env, const nlohmann::json& header, const std::vector<unsigned char>* payload) {
  for (auto& f : env.routing) sock.send(f, zmq::send_flags::sndmore);
  std::string h = header.dump();
  bool more = payload && !payload->empty();
  sock.send(zmq::buffer(h), more ? zmq::send_flags::sndmore : zmq::send_flags::none);
  if (more) sock.send(zmq::buffer(*payload), zmq::send_flags::none);
}

}  // namespace

int run_pool(Engine& engine, const PoolOptions& opt) {
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  std::unique_ptr<zmq::context_t> ctx;
  std::unique_ptr<zmq::socket_t> sock;
  if (rank == 0) {
    ctx = std::make_unique<zmq::context_t>(1);
    sock = std::make_unique<zmq::socket_t>(*ctx, zmq::socket_type::router);
    sock->set(zmq::sockopt::linger, 0);
    sock->bind(opt.endpoint);
    std::fprintf(stderr, "swpool: %d ranks serving on %s\n", size, opt.endpoint.c_str());
  }
  while (true) {
    std::string header;  // validated request header (rank 0), broadcast to all
    Envelope env;
    if (rank == 0) {
      // Block in zmq (no CPU) until a request arrives; answer protocol errors
      // and pings here without waking the other ranks.
      std::vector<zmq::message_t> frames;
      if (!zmq::recv_multipart(*sock, std::back_inserter(frames))) continue;
      size_t delim = 0;
      while (delim < frames.size() && frames[delim].size() != 0) ++delim;
      if (delim + 1 >= frames.size()) continue;  // not our framing: drop
      for (size_t n = 0; n <= delim; ++n) env.routing.push_back(std::move(frames[n]));
      header = frames[delim + 1].to_string();
      try {
        Request r = parse_request(header, size);
        if (r.type == RequestType::render || r.type == RequestType::load) opt.catalog->resolve(r.dataset);
        if (r.type == RequestType::ping) {
          nlohmann::json h = ok_reply(r.id, r.type);
          h["ranks"] = size;
          send_reply(*sock, env, h, nullptr);
          continue;
        }
      } catch (const ProtocolError& e) {
        send_reply(*sock, env, error_reply(request_id_of(header), e), nullptr);
        continue;
      }
    }
    header = broadcast_header(header, opt.idle_sleep_us);
    Request r = parse_request(header, size);  // valid: rank 0 checked it
    Reply reply = engine.handle(r);
    if (rank == 0) send_reply(*sock, env, reply.header, &reply.payload);
    if (r.type == RequestType::shutdown) break;
  }
  return 0;
}

}  // namespace sw
