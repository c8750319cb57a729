// cost_projection.h: the work-balanced methods' input, summed over the ranks' home slabs.
#pragma once

#include "comm/communicator.h"
#include "distribution/home_slab.h"
#include "partition/column_cost.h"
#include "render/crop_clip.h"

namespace sw {

// Collective. Projections of the non-transparent mask (alpha[class] > min_opacity)
// of the whole volume: each rank projects its own z-slab, then all add up. With
// `region`, voxels its crop box and clip planes remove cost nothing (they are not rendered).
CostProjections gather_cost_projections(Communicator& comm, const HomeSlab& home, const std::vector<float>& alpha,
                                        float min_opacity, const VoxelRegion* region = nullptr);

}  // namespace sw
