// cost_projection.h: the work-balanced methods' input, summed over the ranks' home slabs.
#pragma once

#include "comm/communicator.h"
#include "distribution/home_slab.h"
#include "partition/column_cost.h"
#include "render/crop_clip.h"
#include "render/rle.h"

namespace sw {

// Collective. Projections of the non-transparent mask (alpha[class] > min_opacity)
// of the whole volume: each rank projects its own z-slab, then all add up. With
// `region`, voxels its crop box and clip planes remove cost nothing (they are not rendered).
CostProjections gather_cost_projections(Communicator& comm, const HomeSlab& home, const std::vector<float>& alpha,
                                        float min_opacity, const VoxelRegion* region = nullptr);

// Not collective. The two projections a view of principal axis k cuts on, from an encoding
// of the whole volume along k (the replica's, on every rank alike): along[axis_i] (per
// voxel line) and along[axis_j] (per slice and i), and the total. along[axis_k] stays
// empty: only views of principal axis k may use the result. The encoding's stored voxels
// are the mask's (alpha > min_opacity, inside the crop and clip), except the short gaps
// merged into runs, which carry `transparent_cls` (rle.h: the class count) and cost
// nothing; an encoding that keeps footprints (mip, minip) holds more and must not be used.
// Reads the stored voxels only (CThead ct-bone: 0.5 M of 7.4 M), not the volume.
CostProjections cost_projections_from_encoding(const AnyRle& whole, std::array<int, 3> dims,
                                               uint16_t transparent_cls);
// The same for slices [k_begin, k_end) of the encoding's axis only, into `c` (sized on its
// first call for that axis): an axis encoded a part at a time gets its projections a part
// at a time, so that the frame which turns to it does not make them (a pass over every
// stored voxel: 2.7-5 ms of engine's and mrbrain's axis-switch frames at P = 2). The
// encoding needs those slices and every line; the result is the whole pass's, slice by slice.
void add_cost_projection_slices(const AnyRle& encoding, std::array<int, 3> dims, uint16_t transparent_cls,
                                int k_begin, int k_end, CostProjections* c);

}  // namespace sw
