// footprint.h: how much of an image the volume's box covers under a view (parallel projection).
//
// The error estimate (engine/error_estimate.h) calibrates the mean squared error per pixel
// inside the volume's footprint; a frame's expected error then scales with the fraction of its
// pixels the footprint covers (zoom, aspect ratio and view direction change it; pixels outside
// are background in both the shear-warp and the reference image, so they add no error).
#pragma once

#include <array>

#include "geom/vec.h"
#include "view/view.h"

namespace sw {

// Fraction in [0, 1] of the width x height image that the projection of the volume's box
// [-0.5, n - 0.5] (image_from_voxel: the box the reference ray caster integrates) covers:
// the convex hull of the 8 projected corners clipped to the image rectangle, by area.
double footprint_fraction(const View& view, std::array<int, 3> dims, Vec3 spacing);

}  // namespace sw
