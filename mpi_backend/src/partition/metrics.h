// metrics.h: load balance and compositing cost of a partition (what the report tabulates).
#pragma once

#include <cstdint>
#include <vector>

#include "partition/partition.h"

namespace sw {

constexpr int kBytesPerPixel = 16;  // float RGBA, premultiplied: what partial images carry

// PartitionMetrics Definition
struct PartitionMetrics {
  int ranks = 0;                        // P
  int empty_modules = 0;                // modules that read no voxel
  int64_t max_voxels = 0;               // largest module voxel count
  double mean_voxels = 0;               // total voxels / P
  int64_t max_nontransparent = 0;       // largest module non-transparent count
  double mean_nontransparent = 0;       // total non-transparent / P
  int64_t overlap_pixels = 0;           // intermediate pixels blended with `over` across ranks: sum of (cover - 1)
                                        // over each compositing group's partial-image rectangles
  int64_t exchange_bytes = 0;           // partial-image bytes sent between ranks to composite
  int64_t gather_bytes = 0;             // final-pixel bytes sent to rank 0 by the other owners
  int64_t final_pixels = 0;             // final pixels that can see the intermediate image (gathered set)

  double voxel_imbalance() const { return mean_voxels > 0 ? max_voxels / mean_voxels : 1.0; }
  double nontransparent_imbalance() const {
    return mean_nontransparent > 0 ? max_nontransparent / mean_nontransparent : 1.0;
  }
  int64_t bytes() const { return exchange_bytes + gather_bytes; }
};

// Owner rank of every final pixel of a width x height image (row major), by the
// same rule as final_owner but with one table lookup per pixel.
std::vector<int> final_owner_map(const Partition& p, const ViewFactorization& f, int width, int height);

// Metrics of a partition for a final image of width x height pixels.
//   overlap:  merge 0; over / binary_swap: all modules' regions; over_then_merge: per grid column.
//   exchange: merge 0; over / binary_swap: each module sends its region outside its own final tile
//             (direct send; the total binary swap moves for full images is the same, A (P-1));
//             over_then_merge: every slab but the column's root sends its region to the root.
//   gather:   final pixels owned by ranks other than 0 whose (u, v) can read the intermediate image.
PartitionMetrics partition_metrics(const Partition& p, const ViewFactorization& f, int width, int height);

}  // namespace sw
