// cost_projection.h: the work-balanced methods' input, summed over the ranks' home slabs.
#pragma once

#include "comm/communicator.h"
#include "distribution/home_slab.h"
#include "partition/column_cost.h"

namespace sw {

// Collective. Projections of the non-transparent mask (alpha[class] > min_opacity)
// of the whole volume: each rank projects its own z-slab, then all add up.
CostProjections gather_cost_projections(Communicator& comm, const HomeSlab& home, const std::vector<float>& alpha,
                                        float min_opacity);

}  // namespace sw
