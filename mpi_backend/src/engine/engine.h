// engine.h: the distributed render engine every rank runs: resident data sets, partitions,
// repartitioning, module rendering and compositing. Collective: every rank calls handle()
// with the same request, in the same order; rank 0 gets the reply.
//
// It knows nothing of ZeroMQ (swpool's edge) and talks to other ranks only
// through a Communicator, so it runs under MPI and on loopback_comm alike.
#pragma once

#include <array>
#include <climits>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "comm/communicator.h"
#include "comm/switchable_comm.h"
#include "distribution/module_exchange.h"
#include "distribution/module_store.h"
#include "engine/module_render.h"
#include "protocol/dataset_catalog.h"
#include "protocol/protocol.h"

namespace sw {

struct RankFrameStats;  // protocol/render_reply.h

// Where a data set's classified voxels live (distribution/replica.h, module_store.h).
enum class Residency {
  automatic,    // replicated when the memory limit holds a replica (and its encodings), else distributed
  replicated,   // every rank holds the whole classified volume in three axis orders: no repartition traffic
  distributed,  // every rank holds its home slab plus its current module (widened by a margin)
};
// The residency registry, in enum order (swpool --residency; the server's Settings.residency is app/names.py's).
const std::vector<std::string>& residency_names();  // "auto", "replicated", "distributed"
const char* residency_name(Residency r);
Residency residency_from_name(const std::string& s); // throws std::invalid_argument listing the names

// Benchmark and tests only (bench_leave_out, engine/leave_out_test.cpp): turn an engine skip off.
// swpool has no flag for it and no request reaches it: the pool always skips.
struct EngineLeaveOut {
  bool unchanged_modules = true;  // false: distributed residency rebuilds every module store each frame
                                  // (every voxel of every module sent again), as if the case had changed
};

struct EngineSettings {
  DatasetCatalog catalog;                  // data set names -> files
  std::string cache_dir = "/tmp/shearwater-cache";  // decompressed gzip payloads
  size_t memory_limit_bytes = size_t(8) << 30;      // resident data per rank before LRU eviction; the
                                                    // budget that decides the residency under `automatic`
                                                    // and how far distributed stores grow (grow_stores)
  Residency residency = Residency::automatic;       // request-independent: fixed when a data set loads
  EngineLeaveOut leave_out;                         // benchmark and tests only (all skips on by default)
  // Distributed residency: a view that keeps turning (by at most 4.5 degrees a frame) has the modules of the
  // principal axis it turns to next moved and encoded a part a frame before the turn, while the memory
  // limit holds them beside the rest (Engine::place_modules_ahead: it spreads the turn's work, at P = 2
  // for 6-11% more in all; docs/parallel.md). false (tests, A/B runs): each axis's modules move at its turn.
  bool modules_ahead = true;
  // Distributed residency: a repartition keeps what the stores held as well while the memory limit has room
  // for it (exchange_modules' StoreBudget, Engine::store_room), so the views an orbit returns to move nothing.
  // false (tests, A/B runs): the stores stay within the margin whatever the limit.
  bool grow_stores = true;
};

// Reply Definition: header (rank 0 only) and the image bytes.
struct Reply {
  nlohmann::json header;                   // protocol reply header
  std::vector<unsigned char> payload;      // encoded image, empty for non-render replies
};

class Engine {
 public:
  Engine(Communicator& comm, EngineSettings settings);
  ~Engine();

  // Collective. Errors become error replies (the engine stays usable).
  Reply handle(const Request& request);

  // Frame-parallel batches (pool/pool_loop.h): while several requests wait, the
  // pool hands each rank one to render alone: no compositing, no idle rank
  // while rank 0 warps and encodes, so the pool serves more frames per second
  // (the image is the serial one, which every merge method at any P equals).
  // renders_alone: rank 0, between requests: `request` needs nothing of the
  // other ranks (a render of a replicated data set whose classification and
  // three axis encodings are ready, with the default method and compositing).
  bool renders_alone(const Request& request) const;
  // Every rank, with the same batch of requests renders_alone() accepted; rank q
  // renders batch[q] by itself and returns its reply (ranks past the batch an
  // empty one). Not collective: no rank waits for another.
  Reply handle_alone(const std::vector<Request>& batch);
  // handle_alone in two steps, for a pool whose ranks take a batch's frames as they come free
  // (PoolOptions::render_claimed): note_alone, every rank once per batch, before any frame of it (the
  // bookkeeping of every frame, alike on every rank); render_alone, one frame rendered by this rank alone
  // (its reply says `batch`: {frames, slot: this rank}).
  void note_alone(const std::vector<Request>& batch);
  Reply render_alone(const Request& request, size_t frames);

  int rank() const;
  int ranks() const;

 private:
  struct Dataset;
  struct Frame;
  // Loads if needed; may evict others. slice_samples > 1: the volume with interpolated slices
  // (render/interpolated_slices.h), resident as a data set of its own ("name@slice_samples=n").
  Dataset& resident(const std::string& name, int slice_samples = 1);
  Reply render(const Request& r);
  // The stages of a render, in order (each collective).
  void update_classification(Dataset& d, const Request& r);
  Partition plan_partition(Dataset& d, const Request& r, const ViewFactorization& f, Frame& fr, std::string* method);
  void place_modules(Dataset& d, const Partition& part, const ViewFactorization& f, Frame& fr);
  bool stores_cover(const Dataset& d, const Partition& part, const ViewFactorization& f) const;
  void trim_axis_modules(Dataset& d, int axis_in_use, size_t incoming = 0);
  void render_module(Dataset& d, const Request& r, const Partition& part, const ViewFactorization& f, Frame& fr);
  void place_modules_ahead(Dataset& d, const Request& r, const ViewFactorization& f, Frame& fr);  // after it
  struct AheadPart {
    int stored_below = INT_MAX;  // the slices below this are stored as the modules ahead want them
    int slices = 1;              // slices to encode this frame, at most
  };
  bool move_part_ahead(Dataset& d, int axis, int frames_left, Frame& fr, AheadPart* part);  // its exchange
  PartitionOptions partition_options(const Dataset& d, const Request& r, const ViewFactorization& f,
                                     const std::string& method) const;
  ModuleRenderOptions module_options(const Dataset& d, const Request& r, const Frame& fr) const;
  ModuleVoxels module_voxels(const Dataset& d, const Partition& part, int axis_k) const;  // render_module's input
  // This rank's bytes beside `incoming` more for `d` (its frames' buffers at least as admitted), all data sets.
  int64_t usage_with(const Dataset& d, size_t incoming) const;
  StoreBudget store_budget(const Dataset& d, int axis);    // what a repartition of axis's stores may keep
  int64_t store_room(const Dataset& d, int axis_in_use);  // collective: what the stores may grow by
  void encode_replica_axes(Dataset& d, const ViewFactorization& f, Frame& fr);  // render_module's encodings
  std::array<int, 2> axes_ahead(Dataset& d, const ViewFactorization& f);        // the other axes, next first
  void encode_axis_part(Dataset& d, int axis_in_use, int axis);                 // one part of a lazy axis
  void composite_frame(Dataset& d, const Request& r, const Partition& part, const ViewFactorization& f, Frame& fr);
  Reply reply(Dataset& d, const Request& r, const Partition& part, const ViewFactorization& f, Frame& fr);
  // Resident bytes, axes ready, and the page faults since `faults_before` (thread_minor_faults at the start).
  void finish_stats(const Dataset& d, int64_t faults_before, RankFrameStats& s) const;
  void rebalance_strips(Dataset& d, const Partition& part, int axis_k);  // within reply: the next frame's
                                                                         // 1d-balanced cuts on this axis
  Reply status(const Request& r);
  // Gives back buffers, then data sets, least recently used first, until the largest rank's
  // usage (with `keep_buffers` more for `keep`) fits the memory limit.
  void evict_over_limit(const std::string& keep, size_t keep_buffers = 0);
  void admit_buffers(Dataset& d, const Request& r);  // before stage 1: may refuse (too_large)

  SwitchableComm comm_;                    // the pool's ranks, or this rank alone in a batch
  EngineSettings settings_;
  std::map<std::string, std::unique_ptr<Dataset>> datasets_;
  uint64_t clock_ = 0;                     // LRU clock (requests served)
  double started_at_ = 0;                  // for uptime
};

// The method `auto` resolves to: the paper's bound (Eq. 13) says 1-D
// partitioning stops scaling beyond P ~ sqrt(n); beyond it 2-D. Both in their
// work-balanced form, since medical volumes are mostly empty.
std::string auto_method(int ranks, int n_cut);

// 1d-balanced: the next frame's strip shares (they sum to 1), half-way from `shares` towards those
// at which every rank would end its strip at once, rank q ending at fixed_ms[q] + x_q / speed[q]
// for a cost x_q of the `cost` in all (speed: cost per ms; fixed_ms: its time the strip's size does
// not change). With no fixed time that is the speed shares. A share is at least 0.05 / P.
std::vector<double> next_strip_shares(std::vector<double> shares, const std::vector<double>& speed,
                                      const std::vector<double>& fixed_ms, double cost);

}  // namespace sw
