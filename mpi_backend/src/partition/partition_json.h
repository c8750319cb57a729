// partition_json.h: the JSON form of a partition and its metrics (swpartition --json, the report).
#pragma once

#include <nlohmann/json.hpp>

#include "partition/metrics.h"
#include "partition/partition.h"

namespace sw {

// {"method", "case", "tan_theta", "cut_axis", "grid": [Pv, Ph], "compositing", "n_cut", "n_other", "nk",
//  "extent", "other_extent", "modules": [{"rank", "row", "col", "slices": [lo, hi], "region_u", "region_v",
//  "strip", "final": [lo, hi] (null for an unbounded end), "owns_final", "voxels", "nontransparent",
//  "empty", "front_to_back", and with per_slice "needed" / "owned": [[lo, hi], ...] per slice}]}
nlohmann::json partition_to_json(const Partition& p, bool per_slice);
nlohmann::json metrics_to_json(const PartitionMetrics& m);

}  // namespace sw
