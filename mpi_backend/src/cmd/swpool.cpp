// swpool.cpp: the persistent MPI rank pool: `mpirun -np P swpool --endpoint E --data-dir D ...`.
#include <CLI/CLI.hpp>

#include <cstdio>

#include "comm/mpi_comm.h"
#include "engine/engine.h"
#include "pool/pool_loop.h"

int main(int argc, char** argv) {
  sw::MpiSession mpi(&argc, &argv);
  CLI::App app{"swpool: persistent shear-warp rank pool; rank 0 serves the wire protocol (proto/README.md) over ZeroMQ"};
  sw::PoolOptions opt;
  sw::EngineSettings settings;
  std::vector<std::string> dirs;
  double memory_limit_mb = 8192;
  app.add_option("--endpoint", opt.endpoint, "ZeroMQ endpoint rank 0 binds (ipc://... or tcp://127.0.0.1:PORT)")
      ->capture_default_str();
  app.add_option("--data-dir", dirs, "folder of data sets (NAME.json + raw, or NAME.nrrd); repeatable")->required();
  app.add_option("--cache-dir", settings.cache_dir, "folder for decompressed gzip payloads")->capture_default_str();
  app.add_option("--memory-limit-mb", memory_limit_mb, "resident data per rank before least-recently-used eviction")
      ->check(CLI::Range(1.0, 1e7))
      ->capture_default_str();
  app.add_option("--idle-sleep-us", opt.idle_sleep_us, "sleep between MPI tests while idle (latency vs idle CPU)")
      ->check(CLI::Range(10, 100000))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  settings.catalog.dirs = dirs;
  settings.memory_limit_bytes = static_cast<size_t>(memory_limit_mb * 1024 * 1024);
  opt.catalog = &settings.catalog;
  try {
    auto comm = sw::MpiComm::world();
    sw::Engine engine(*comm, settings);
    return sw::run_pool(engine, opt);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "swpool: fatal: %s\n", e.what());
    return 1;
  }
}
