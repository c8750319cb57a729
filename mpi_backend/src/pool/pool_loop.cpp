// pool_loop.cpp: swpool's edge: ZeroMQ on rank 0, the idle-friendly request broadcast, the serve loop.
//
// Idle cost: Open MPI's blocking collectives busy-poll (STACK-NOTES: three
// idle ranks in MPI_Bcast used both cores). So no rank waits for the next
// request inside MPI. Rank 0 blocks in zmq_poll on the client socket (no CPU);
// the other ranks block in a ZeroMQ SUB socket connected to rank 0's PUB
// (no CPU either). When a request arrives, rank 0 publishes one wake-up byte
// and then broadcasts the header over MPI, which every rank has just joined,
// so the busy-poll lasts microseconds. When the ranks do not share one host
// (ipc needs a shared file system namespace), the fallback is MPI_Ibcast +
// MPI_Test with a short sleep between tests (a few percent of a core).
#include "pool/pool_loop.h"

#include <mpi.h>

#include <chrono>
#include <cstring>
#include <unistd.h>
#include <cstdio>
#include <thread>
#include <zmq.hpp>
#include <zmq_addon.hpp>

#include "engine/engine.h"

namespace sw {

namespace {

// The wake-up channel from rank 0 to the other ranks (see the top of the file).
class WakeChannel {
 public:
  WakeChannel(zmq::context_t& ctx, int rank, const std::string& endpoint) : rank_(rank) {
    if (endpoint.empty()) return;  // fallback: MPI polling
    if (rank_ == 0) {
      sock_ = std::make_unique<zmq::socket_t>(ctx, zmq::socket_type::pub);
      sock_->set(zmq::sockopt::linger, 0);
      sock_->bind(endpoint);
    } else {
      sock_ = std::make_unique<zmq::socket_t>(ctx, zmq::socket_type::sub);
      sock_->set(zmq::sockopt::subscribe, "");
      sock_->connect(endpoint);
    }
  }
  bool active() const { return sock_ != nullptr; }
  // Rank 0: wake everybody. Others: block until woken.
  void wake() { sock_->send(zmq::str_buffer("w"), zmq::send_flags::none); }
  void wait() {
    zmq::message_t m;
    while (!sock_->recv(m, zmq::recv_flags::none)) {
    }
  }

 private:
  int rank_;
  std::unique_ptr<zmq::socket_t> sock_;
};

// True when every rank runs on the host rank 0 runs on.
bool single_host() {
  char name[MPI_MAX_PROCESSOR_NAME] = {};
  int len = 0;
  MPI_Get_processor_name(name, &len);
  char root[MPI_MAX_PROCESSOR_NAME] = {};
  std::memcpy(root, name, sizeof root);
  MPI_Bcast(root, MPI_MAX_PROCESSOR_NAME, MPI_CHAR, 0, MPI_COMM_WORLD);
  int same = std::strcmp(root, name) == 0, all = 0;
  MPI_Allreduce(&same, &all, 1, MPI_INT, MPI_MIN, MPI_COMM_WORLD);
  return all != 0;
}

// Broadcast of one request header from rank 0; waits without spinning.
std::string broadcast_header(const std::string& header, WakeChannel& wake, int idle_sleep_us) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  uint64_t length = header.size();
  if (wake.active()) {
    if (rank == 0) wake.wake();
    else wake.wait();
    MPI_Bcast(&length, 1, MPI_UINT64_T, 0, MPI_COMM_WORLD);
  } else {
    MPI_Request req;
    MPI_Ibcast(&length, 1, MPI_UINT64_T, 0, MPI_COMM_WORLD, &req);
    int done = 0;
    while (true) {
      MPI_Test(&req, &done, MPI_STATUS_IGNORE);
      if (done) break;
      std::this_thread::sleep_for(std::chrono::microseconds(idle_sleep_us));
    }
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
  zmq::context_t wake_ctx(1);
  // Wake-up endpoint: rank 0's, unique per pool, shared with the others.
  std::string wake_endpoint;
  if (size > 1 && single_host()) {
    char ep[256] = {};
    if (rank == 0) std::snprintf(ep, sizeof ep, "ipc:///tmp/shearwater-wake-%d.sock", static_cast<int>(::getpid()));
    MPI_Bcast(ep, sizeof ep, MPI_CHAR, 0, MPI_COMM_WORLD);
    wake_endpoint = ep;
  }
  // Rank 0 binds the PUB first; the others connect their SUBs after the barrier.
  std::unique_ptr<WakeChannel> wake;
  if (rank == 0) wake = std::make_unique<WakeChannel>(wake_ctx, rank, wake_endpoint);
  MPI_Barrier(MPI_COMM_WORLD);
  if (rank != 0) wake = std::make_unique<WakeChannel>(wake_ctx, rank, wake_endpoint);
  // A PUB drops messages to subscribers still joining: give the subscriptions
  // time to reach rank 0 before the first request (start-up only).
  if (!wake_endpoint.empty()) std::this_thread::sleep_for(std::chrono::milliseconds(200));
  MPI_Barrier(MPI_COMM_WORLD);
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
    header = broadcast_header(header, *wake, opt.idle_sleep_us);
    Request r = parse_request(header, size);  // valid: rank 0 checked it
    Reply reply = engine.handle(r);
    if (rank == 0) send_reply(*sock, env, reply.header, &reply.payload);
    if (r.type == RequestType::shutdown) break;
  }
  if (rank == 0 && !wake_endpoint.empty()) ::unlink(wake_endpoint.c_str() + std::strlen("ipc://"));
  return 0;
}

}  // namespace sw
