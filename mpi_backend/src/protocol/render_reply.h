// render_reply.h: the reply header of a render (proto/schema/reply.json), from typed per-rank figures.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <type_traits>
#include <vector>

#include <nlohmann/json.hpp>

#include "partition/partition.h"
#include "protocol/protocol.h"
#include "view/factorization.h"

namespace sw {

// The name of the host this process runs on (gethostname, truncated to 63 characters), read once.
using HostName = std::array<char, 64>;
const HostName& this_host_name();

// Minor page faults of the calling thread so far (getrusage RUSAGE_THREAD; 0 where it is unavailable).
int64_t thread_minor_faults();

// RankFrameStats Definition: one rank's figures for one frame, gathered at rank 0 as bytes.
struct RankFrameStats {
  double started_ms = 0;          // steady-clock time this rank started the request (ms; one host's clock)
  double classify_ms = 0;         // classification table (0 unless the TF, shading or threshold changed)
  double plan_ms = 0;             // view factorization and partition, cost projection included
  double repartition_ms = 0;      // module placement: exchange (distributed) or bookkeeping (replicated)
  double render_ms = 0;           // module render: encoding when needed plus compositing its slices
  double encode_rle_ms = 0;       // of which run-length encoding on this frame's path
  double warp_ms = 0;             // intermediate -> final pixels on this rank
  double composite_ms = 0;        // `over` and placement of received pixels on this rank
  int64_t voxels = 0;             // voxels of the module (owned)
  int64_t voxels_composited = 0;  // samples blended
  int64_t bytes_sent = 0;         // payload bytes sent to other ranks in this frame
  int64_t bytes_moved = 0;        // of which voxel bytes moved by a repartition
  int64_t resident_bytes = 0;     // everything this rank keeps for the data set
  int64_t planning_bytes = 0;     // of which the cuts' projections and tables
  int32_t repartitioned = 0;      // 1: the module stores were rebuilt (distributed)
  int32_t reencoded = 0;          // 1: the frame waited for a run-length encoding
  int32_t axes_ready = 0;         // replicated: bit a set when principal axis a's encoding is ready (this rank)
  int32_t page_faults = 0;        // minor page faults of this rank's main thread in the frame: first touch of new
                                  // memory (new encodings and stores; about 1.5 us each on this project's VMs)
  HostName host = this_host_name();  // where this rank runs (ranks[].host): every rank fills its own
};
static_assert(std::is_trivially_copyable_v<RankFrameStats>, "gathered as raw bytes");

// What rank 0 knows about the frame as a whole.
struct FrameSummary {
  std::string method;             // the partition method that ran (auto resolved)
  std::string residency;          // "replicated" | "distributed"
  double encode_ms = 0;           // image encoding on rank 0
  double total_ms = 0;            // the whole request in the pool
};

// The ok reply of a render request: partition, timings (maxima over ranks,
// encode rank 0's), repartition and traffic totals, and one entry per rank.
nlohmann::json render_reply(const Request& r, const Partition& part, const ViewFactorization& f,
                            const std::vector<RankFrameStats>& ranks, const FrameSummary& frame);

}  // namespace sw
