// swpool.cpp: the persistent MPI rank pool: `mpirun -np P swpool --endpoint E --data-dir D ...`.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <optional>
#include <stdexcept>

#include "comm/mpi_comm.h"
#include "engine/engine.h"
#include "engine/error_estimate.h"
#include "pool/pool_loop.h"
#include "pool/reply_ring.h"
#include "pool/zmq_request_source.h"
#include "pool/futex_wake_signal.h"

namespace {

// The keys of --curve, from the environment mpirun forwarded (-x); a missing or malformed key is fatal.
sw::CurveKeys curve_keys_from_environment() {
  auto key = [](const char* name) {
    const char* v = std::getenv(name);
    if (!v || std::strlen(v) != 40) throw std::runtime_error(std::string("--curve needs ") + name + " (a 40-character Z85 key)");
    return std::string(v);
  };
  return {key("SHEARWATER_POOL_SECRET_KEY"), key("SHEARWATER_CLIENT_PUBLIC_KEY")};
}

}  // namespace

int main(int argc, char** argv) {
  sw::MpiSession mpi(&argc, &argv);
  CLI::App app{"swpool: persistent shear-warp rank pool; rank 0 serves the wire protocol (proto/README.md) over ZeroMQ"};
  sw::PoolOptions opt;
  std::string endpoint = "ipc:///tmp/shearwater-pool.sock";  // ZeroMQ endpoint rank 0 binds
  sw::EngineSettings settings;
  std::vector<std::string> dirs;
  double memory_limit_mb = 8192;
  app.add_option("--endpoint", endpoint, "ZeroMQ endpoint rank 0 binds (ipc://... or tcp://127.0.0.1:PORT)")
      ->capture_default_str();
  std::string ping_endpoint;  // empty: pings on the endpoint, answered by rank 0's socket thread
  app.add_option("--ping-endpoint", ping_endpoint,
                 "a second endpoint rank 0 binds for pings only (the server's heartbeat). With it, rank 0's main thread "
                 "owns the endpoint's socket itself (no hop through the socket thread per request) and the socket "
                 "thread answers pings here while the main thread renders")
      ->capture_default_str();
  app.add_option("--data-dir", dirs, "folder of data sets (NAME.json + raw, or NAME.nrrd); repeatable")->required();
  app.add_option("--cache-dir", settings.cache_dir, "folder for decompressed gzip payloads")->capture_default_str();
  app.add_option("--memory-limit-mb", memory_limit_mb, "resident data per rank before least-recently-used eviction")
      ->check(CLI::Range(1.0, 1e7))
      ->capture_default_str();
  std::string residency = sw::residency_name(sw::Residency::automatic);
  app.add_option("--residency", residency,
                 "where voxels live: replicated (every rank holds the whole classified volume; no repartition "
                 "traffic), distributed (each rank its slab plus its module), auto (replicated when the memory "
                 "limit holds it)")
      ->check(CLI::IsMember(sw::residency_names()))
      ->capture_default_str();
  app.add_option("--idle-sleep-us", opt.idle.poll_us, "sleep between MPI tests while idle (latency vs idle CPU)")
      ->check(CLI::Range(10, 100000))
      ->capture_default_str();
  bool frame_batches = true;
  app.add_option("--frame-batches", frame_batches,
                 "while several render requests wait, render one per rank at once (each rank alone, the serial "
                 "image) instead of each with every rank: more frames per second under many clients")
      ->capture_default_str();
  opt.batch_rounds = 4;
  app.add_option("--batch-rounds", opt.batch_rounds,
                 "frames per rank a frame-parallel batch may hold: with more requests waiting than ranks, a batch takes "
                 "up to this many x P of them and the ranks meet once per batch (with --claim-frames each rank takes the "
                 "next frame when it is done; without, rank q renders q, q + P, ... in whole rounds). 4: at 8 clients "
                 "(P = 2, cthead 256) 4 with claims gave 1.24x the frames/s of 1 without them, and 1.07x of 4 without")
      ->check(CLI::Range(1, 16))
      ->capture_default_str();
  bool claim_frames = true;
  app.add_option("--claim-frames", claim_frames,
                 "in a frame-parallel batch each rank takes the next frame when it is done with its last (one host), "
                 "instead of a fixed share (rank q: frames q, q + P, ...): a rank whose core other work shares "
                 "renders fewer; a batch starts with up to --batch-rounds x P frames and takes the renders that "
                 "arrive while it runs")
      ->capture_default_str();
  int wake_spin_us = 0;
  app.add_option("--wake-spin-us", wake_spin_us,
                 "after a request, ranks other than 0 spin this long for the next one before sleeping "
                 "(lower latency in an orbit, CPU the server and client may need)")
      ->check(CLI::Range(0, 100000))
      ->capture_default_str();
  bool estimate = true;
  app.add_option("--estimate", estimate,
                 "report each frame's expected error against the reference ray caster (estimated_rmse) and honour "
                 "quality.max_rmse, from calibrations rank 0 runs at idle priority (docs/estimate.md)")
      ->capture_default_str();
  sw::EstimatorOptions estimator_options;
  app.add_option("--estimate-cache", estimator_options.max_entries, "calibrations kept (data set x transfer function)")
      ->check(CLI::Range(1, 4096))
      ->capture_default_str();
  double estimate_max_mvoxels = 16.8;
  app.add_option("--estimate-max-mvoxels", estimate_max_mvoxels,
                 "largest copy of a volume a calibration renders, in millions of voxels (larger volumes are "
                 "subsampled); rank 0 holds it only while a calibration runs")
      ->check(CLI::Range(0.001, 1e4))
      ->capture_default_str();
  unsigned reply_slots = 8;
  app.add_option("--reply-slots", reply_slots,
                 "slots of the reply ring (ipc:// endpoints only): shared memory a server on this host maps once, so a "
                 "reply's image is copied there instead of sent through the socket (0: every reply carries its bytes)")
      ->check(CLI::Range(0u, 48u))
      ->capture_default_str();
  double reply_slot_mb = 4;
  app.add_option("--reply-slot-mb", reply_slot_mb,
                 "room of one reply-ring slot (a larger reply carries its bytes; 4 MiB holds a 1024x1024 RGBA frame)")
      ->check(CLI::Range(0.0625, 256.0))
      ->capture_default_str();
  bool curve = false;
  app.add_flag("--curve", curve,
               "CURVE-encrypt the tcp:// endpoint: rank 0's secret key and the one client public key it admits "
               "come from the environment (SHEARWATER_POOL_SECRET_KEY, SHEARWATER_CLIENT_PUBLIC_KEY; Z85), "
               "never the command line, which other users see");
  CLI11_PARSE(app, argc, argv);
  settings.catalog.dirs = dirs;
  settings.residency = sw::residency_from_name(residency);
  settings.memory_limit_bytes = static_cast<size_t>(memory_limit_mb * 1024 * 1024);
  opt.catalog = &settings.catalog;
  try {
    auto comm = sw::MpiComm::world();
    sw::Engine engine(*comm, settings);
    if (frame_batches) {
      opt.renders_alone = [&engine](const sw::Request& r) { return engine.renders_alone(r); };
      opt.handle_alone = [&engine](const std::vector<sw::Request>& batch) { return engine.handle_alone(batch); };
      if (claim_frames) {
        opt.note_alone = [&engine](const std::vector<sw::Request>& batch) { engine.note_alone(batch); };
        opt.render_claimed = [&engine](const sw::Request& r, size_t frames) { return engine.render_alone(r, frames); };
      }
    }
    std::unique_ptr<sw::ErrorEstimator> estimator;  // rank 0's
    if (estimate && comm->rank() == 0) {
      estimator = std::make_unique<sw::ErrorEstimator>(
          sw::file_volume_source(settings.catalog, settings.cache_dir, static_cast<size_t>(estimate_max_mvoxels * 1e6)),
          estimator_options);
      opt.resolve = [&estimator](sw::Request& r, std::string& header) { return estimator->resolve(r, header); };
      opt.annotate = [&estimator](const sw::Request& r, const nlohmann::json& note, nlohmann::json& h) {
        estimator->annotate(r, note, h);
      };
    }
    zmq::context_t zmq_context(1);
    std::unique_ptr<sw::WakeSignal> wake = sw::make_futex_wake_signal(*comm, wake_spin_us);
    opt.idle.wake = wake.get();
    std::unique_ptr<sw::ReplyRing> ring;            // rank 0's reply ring (outlives the source)
    std::unique_ptr<sw::ZmqRequestSource> clients;  // rank 0's client socket
    if (comm->rank() == 0) {
      // Only on ipc:// (the server is on this host by construction); a tcp:// endpoint may be another host's.
      if (endpoint.rfind("ipc://", 0) == 0)
        ring = sw::make_reply_ring(reply_slots, static_cast<size_t>(reply_slot_mb * 1024 * 1024) / 64 * 64);
      clients = std::make_unique<sw::ZmqRequestSource>(zmq_context, endpoint, comm->size(),
                                                       curve ? std::optional(curve_keys_from_environment()) : std::nullopt,
                                                       wake.get(), ring.get(), ping_endpoint);
      std::fprintf(stderr, "swpool: %d ranks serving on %s%s%s\n", comm->size(), endpoint.c_str(),
                   ping_endpoint.empty() ? "" : ", pings on ", ping_endpoint.c_str());
    }
    sw::serve_requests(*comm, [&engine](const sw::Request& r) { return engine.handle(r); }, clients.get(), opt);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "swpool: fatal: %s\n", e.what());
    return 1;
  }
}
