// pool_loop.h: the serve loop of swpool (ZeroMQ ROUTER on rank 0, MPI broadcast of requests).
#pragma once

#include <string>

#include "protocol/dataset_catalog.h"

namespace sw {

class Engine;

struct PoolOptions {
  std::string endpoint = "ipc:///tmp/shearwater-pool.sock";  // ZeroMQ endpoint rank 0 binds
  const DatasetCatalog* catalog = nullptr;                    // for rank 0's early not_found replies
  int idle_sleep_us = 500;                                     // sleep between MPI_Test calls while idle
};

// Serves requests until a shutdown request. Every rank calls it.
int run_pool(Engine& engine, const PoolOptions& options);

}  // namespace sw
