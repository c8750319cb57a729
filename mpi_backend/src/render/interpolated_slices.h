// interpolated_slices.h: slices interpolated between the voxel slices of an anisotropic volume's
// coarsest axis (RenderOptions::slice_samples, request quality.slice_samples).
//
// Shear-warp samples the volume once per voxel slice along the principal axis and
// interpolates pre-classified voxels bilinearly inside a slice. On 1:1:2 data (CThead, MRbrain)
// both are twice as coarse along z as along x and y: an opaque surface is sampled every 2 mm
// along z-principal rays (the "wood-grain" rings on the skull, concentric bands on a sphere) and
// at 2 mm along z inside the slices of x- and y-principal views. The fix of the shear-warp
// literature is to insert interpolated slices: with `samples` = n, n - 1 slices between each pair
// of voxel slices along the coarsest axis, their scalar values interpolated linearly BEFORE
// classification (so the new slices are classified, shaded and opacity-corrected like voxel
// slices, for the thinner step the factorization then computes).
//
// The interpolated volume is an ordinary volume ((N - 1) n + 1 slices at spacing s / n): every
// renderer, partition method and residency handles it unchanged, and its trilinear field is the
// original's (its new samples lie on it). Its centre ((N - 1) / 2 slices) and so the camera
// framing (image_from_voxel) stay; only the box's ends move in by half a new slice. n is capped
// at floor(coarse spacing / smallest spacing): the smallest spacing, which opacity is given per
// (the reference length), does not change, so the transfer function means the same.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "render/volume.h"

namespace sw {

constexpr int kMaxSliceSamples = 4;  // the request's limit (proto/schema/request.json quality.slice_samples)

// The axis with the largest spacing (the lowest-numbered on a tie).
int coarsest_axis(Vec3 spacing);

// Samples per voxel slice a volume of `spacing` takes when `requested` are asked for: at most
// floor(coarse / smallest spacing) (1 for isotropic data). Throws std::invalid_argument unless
// 1 <= requested <= kMaxSliceSamples.
int effective_slice_samples(Vec3 spacing, int requested);

// Size of the interpolated volume: (dims[axis] - 1) * samples + 1 along `axis`.
std::array<int, 3> interpolated_dims(std::array<int, 3> dims, int axis, int samples);

// Source slices (along z) that interpolated slices [z_begin, z_end) of the interpolated volume need:
// [*src_begin, *src_end) of the original nz slices. Along x or y (axis != 2) the z slices are the same.
void source_slices(int axis, int samples, int nz, int z_begin, int z_end, int* src_begin, int* src_end);

// Slices [z_begin, z_end) (along z, indices of the interpolated volume) of the volume interpolated
// along `axis`, from `src`, which holds slices [src_z0, src_z0 + src.dims[2]) of the original (as
// source_slices says). Each value is a + w (b - a), w = t / samples, from the same two voxels
// whatever the slab, so slabs of several ranks equal the whole volume's slices bit for bit.
// The result keeps src's dtype and value_range (interpolation stays inside it).
Volume interpolate_slices(const Volume& src, int src_z0, int axis, int samples, int z_begin, int z_end);

// The whole volume interpolated along its coarsest axis (samples as effective_slice_samples gives).
Volume interpolate_slices(const Volume& v, int samples);

// Shading normals of the interpolated slices. Central differences of the interpolated volume
// (compute_normals of interpolate_slices' result) are, along the interpolated axis, one-sided
// slopes of the linear interpolation: constant between two voxel slices and jumping at each,
// which shades an opaque surface in rings one new slice apart (cthead slice_samples 2: RMSE 6.05;
// docs/quality.md). The reference (and the trilinear field) interpolates the voxels' gradients
// instead. These codes do the same: the original's central-difference gradients (gradient_at)
// of the two voxels a new sample lies between, interpolated linearly with interpolate_slices'
// weight, negated and encoded as compute_normals does (cthead 5.01 in the bench's emulation).
// At the voxel slices (weight 0) they equal compute_normals of the original bit for bit.
//
// Slices [z_begin, z_end) (indices of the interpolated volume) from `src`, which holds slices
// [src_z0, src_z0 + src.dims[2]) of the original's nz slices: source_normal_slices says which
// (one more each side than source_slices, for the central differences). x fastest, as
// compute_normals; slabs equal the whole volume bit for bit.
std::vector<uint16_t> interpolated_normals(const Volume& src, int src_z0, int nz, int axis, int samples, int z_begin,
                                           int z_end);
// The whole volume's, along its coarsest axis (samples as effective_slice_samples gives).
std::vector<uint16_t> interpolated_normals(const Volume& v, int samples);
// The lengths of the same interpolated gradients (physical units, x fastest; 0 where the gradient is
// zero): what the normal codes drop, and post-classification weights its taps' shading by
// (post_classification.h). At the voxel slices they equal gradient_magnitudes of the original.
std::vector<float> interpolated_gradient_magnitudes(const Volume& src, int src_z0, int nz, int axis, int samples,
                                                    int z_begin, int z_end);
std::vector<float> interpolated_gradient_magnitudes(const Volume& v, int samples);
// Source slices interpolated_normals reads for interpolated slices [z_begin, z_end): source_slices
// widened by one slice on each side (clamped to [0, nz)).
void source_normal_slices(int axis, int samples, int nz, int z_begin, int z_end, int* src_begin, int* src_end);

}  // namespace sw
