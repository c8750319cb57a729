// frame_batch.h: frame-parallel batches: while requests wait, one frame per rank.
//
// A pool that renders every frame with all ranks spends part of each frame with
// ranks idle (rank 0 warps, finishes and encodes; the others wait) and in
// compositing. When several clients keep the queue full, rank 0 instead hands
// each rank a waiting request of its own (Engine::renders_alone says which may
// be: no classification or encoding to build, no asked-for parallel layout).
// Every frame is then the serial image, which every merge method at any P
// equals bitwise, so a client cannot tell a batched frame by its pixels; the
// reply says it (`batch`). The ranks send their replies to rank 0, which owns
// the client socket.
#pragma once

#include <chrono>
#include <deque>
#include <string>
#include <vector>

#include "comm/communicator.h"
#include "engine/engine.h"
#include "pool/request_source.h"
#include "protocol/protocol.h"

namespace sw {

// WaitingRequest Definition: a request rank 0 screened and has not served yet.
struct WaitingRequest {
  std::string header;                              // as received
  Request request;                                 // parsed
  Envelope from;                                   // who asked
  std::chrono::steady_clock::time_point received;  // when rank 0 took it
  nlohmann::json note;                             // PoolOptions::resolve's note for annotate (null: none)
};

// The batch's headers as one broadcast: a count, then each length and its bytes.
void encode_batch(const std::deque<WaitingRequest>& waiting, size_t n, std::vector<uint8_t>& wire);
std::vector<std::string> decode_batch(const std::vector<uint8_t>& wire);

// A rank's reply of a batch, to rank 0 (point to point: header text, then payload).
void send_reply_to_root(Communicator& comm, const Reply& reply);
Reply receive_reply_from(Communicator& comm, int rank);

}  // namespace sw
