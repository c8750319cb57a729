// pool_loop.h: the rank pool's serve loop: rank 0 receives, every rank handles, rank 0 replies.
//
// Written against Communicator and RequestSource only (no MPI, no ZeroMQ), so
// it runs on loopback threads in its tests; swpool plugs in MpiComm, a ZeroMQ
// ROUTER source and the futex wake-up signal (pool/futex_wake_signal, cmd/swpool.cpp).
#pragma once

#include <functional>
#include <optional>

#include "comm/communicator.h"
#include "engine/engine.h"
#include "pool/request_source.h"
#include "protocol/dataset_catalog.h"

namespace sw {

// Collective: every rank handles every broadcast request, in the same order; rank 0's reply is sent.
using RequestHandler = std::function<Reply(const Request&)>;

struct PoolOptions {
  const DatasetCatalog* catalog = nullptr;  // rank 0 answers unknown data sets itself (null: no check)
  IdleWait idle;                            // how ranks wait for the next request (comm/idle_wait.h)
  // Frame-parallel batches (pool/frame_batch.h; null: every request is handled by all ranks together):
  // while requests wait, rank 0 gives up to one per rank of those renders_alone accepts, and every
  // rank calls handle_alone with the batch (Engine::renders_alone, Engine::handle_alone).
  std::function<bool(const Request&)> renders_alone;
  std::function<Reply(const std::vector<Request>&)> handle_alone;
  // Frames per rank a batch may hold (at least 1): with more requests waiting than ranks, a batch of
  // batch_rounds * P (whole rounds only) goes in rounds of P, each rank rendering one frame per round and
  // sending it on without waiting for the others; the ranks meet once per batch instead of once per round.
  int batch_rounds = 1;
  // Frames taken as ranks come free (pool/frame_batch.h, FrameClaims; both set, every rank on one host;
  // else the fixed share above): a batch starts with up to batch_rounds * P frames, not only whole rounds,
  // each rank renders the batch's next frame when it is done with its last, and rank 0 adds the renders that
  // arrive while the batch runs (between its own frames) until one that may not go alone waits or none is
  // left. note_alone: every rank, once per batch before its frames (Engine::note_alone); render_claimed: one
  // frame of a batch of `frames` rendered by this rank alone (Engine::render_alone).
  std::function<void(const std::vector<Request>&)> note_alone;
  std::function<Reply(const Request&, size_t frames)> render_claimed;
  // Error estimates (engine/error_estimate.h; null: none), both on rank 0 only. resolve: as a
  // request is screened; may change it and its header text (which the other ranks parse, so every
  // rank renders what it says) and returns a note. annotate: adds fields to each reply, with the note.
  std::function<nlohmann::json(Request&, std::string& header)> resolve;
  std::function<void(const Request&, const nlohmann::json& note, nlohmann::json& reply_header)> annotate;
};

// The reply rank 0 gives at once, without the other ranks, to a request that
// needs no engine: a ping. Null for anything else. The serve loop uses it, and
// so does swpool's client-socket thread, which answers pings while the engine
// works on a long render (the server's heartbeat, /health).
std::optional<nlohmann::json> immediate_reply(const std::string& header, int ranks);

// Serves requests until a shutdown request, which is handled, answered and
// ends the loop on every rank. Every rank calls it; `source` is used on rank 0
// only (the others may pass null). Pings and requests rank 0 refuses (bad
// header, unknown data set) are answered by rank 0 alone: the other ranks
// stay asleep. Requests are answered in arrival order.
void serve_requests(Communicator& comm, const RequestHandler& handle, RequestSource* source, const PoolOptions& options);

}  // namespace sw
