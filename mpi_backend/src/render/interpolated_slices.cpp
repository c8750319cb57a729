// interpolated_slices.cpp: slices interpolated along the coarsest axis (see interpolated_slices.h).
#include "render/interpolated_slices.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "render/classification.h"

namespace sw {

namespace {

// The two source positions (of n_src along the axis) and the weight of interpolated index p:
// every interpolated value and normal takes a + w (b - a) from these.
void taps(int p, int samples, int n_src, int* a, int* b, float* w) {
  *a = p / samples;
  const int t = p % samples;
  *b = t == 0 ? *a : std::min(*a + 1, n_src - 1);
  *w = static_cast<float>(t) / static_cast<float>(samples);
}

}  // namespace

int coarsest_axis(Vec3 spacing) {
  int a = 0;
  for (int b = 1; b < 3; ++b)
    if (spacing[b] > spacing[a]) a = b;
  return a;
}

int effective_slice_samples(Vec3 spacing, int requested) {
  if (requested < 1 || requested > kMaxSliceSamples)
    throw std::invalid_argument("slice_samples must be in [1, " + std::to_string(kMaxSliceSamples) + "] (got " +
                                std::to_string(requested) + ")");
  const double smallest = std::min({spacing.x, spacing.y, spacing.z});
  if (!(smallest > 0)) return 1;
  // A relative 1e-9 so that 2.0 / 1.0 stored with round-off still allows 2.
  const int cap = static_cast<int>(std::floor(spacing[coarsest_axis(spacing)] / smallest * (1 + 1e-9)));
  return std::clamp(requested, 1, std::max(1, cap));
}

std::array<int, 3> interpolated_dims(std::array<int, 3> dims, int axis, int samples) {
  if (dims[axis] > 1) dims[axis] = (dims[axis] - 1) * samples + 1;
  return dims;
}

void source_slices(int axis, int samples, int nz, int z_begin, int z_end, int* src_begin, int* src_end) {
  if (axis != 2 || z_begin >= z_end) {
    *src_begin = z_begin;
    *src_end = z_end;
    return;
  }
  *src_begin = z_begin / samples;
  *src_end = std::min(nz, (z_end - 1) / samples + 2);  // the slice after the last one's lower neighbour
}

Volume interpolate_slices(const Volume& src, int src_z0, int axis, int samples, int z_begin, int z_end) {
  Volume out;
  out.dtype = src.dtype;
  out.value_range = src.value_range;
  out.name = src.name;
  out.spacing = src.spacing;
  out.dims = src.dims;
  const int n_axis = axis == 2 ? -1 : src.dims[axis];  // along z the slab does not know the volume's size
  if (axis != 2) out.dims = interpolated_dims(src.dims, axis, samples);
  out.dims[2] = std::max(0, z_end - z_begin);
  if (axis == 2 || n_axis > 1) out.spacing[axis] = src.spacing[axis] / samples;
  out.data.resize(out.voxel_count());
  const int nx = out.dims[0], ny = out.dims[1];
  size_t o = 0;
  for (int z = z_begin; z < z_end; ++z) {
    int za = z, zb = z;
    float wz = 0;
    if (axis == 2) {
      taps(z, samples, src_z0 + src.dims[2], &za, &zb, &wz);
      if (za < src_z0 || zb >= src_z0 + src.dims[2])
        throw std::invalid_argument("interpolate_slices: the source slab does not hold slice " + std::to_string(z));
    }
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x, ++o) {
        int p0[3] = {x, y, za - src_z0}, p1[3] = {x, y, zb - src_z0};
        float w = wz;
        if (axis != 2) {
          const int p = axis == 0 ? x : y;
          int a, b;
          taps(p, samples, n_axis, &a, &b, &w);
          p0[axis] = a;
          p1[axis] = b;
        }
        const float va = src.at(p0[0], p0[1], p0[2]), vb = src.at(p1[0], p1[1], p1[2]);
        out.data[o] = va + w * (vb - va);  // exactly va at the voxel slices (w = 0)
      }
  }
  return out;
}

Volume interpolate_slices(const Volume& v, int samples) {
  const int axis = coarsest_axis(v.spacing);
  const int s = effective_slice_samples(v.spacing, samples);
  const int nz = interpolated_dims(v.dims, axis, s)[2];
  Volume out = interpolate_slices(v, 0, axis, s, 0, axis == 2 ? nz : v.dims[2]);
  return out;
}

void source_normal_slices(int axis, int samples, int nz, int z_begin, int z_end, int* src_begin, int* src_end) {
  source_slices(axis, samples, nz, z_begin, z_end, src_begin, src_end);
  if (*src_begin >= *src_end) return;
  *src_begin = std::max(0, *src_begin - 1);
  *src_end = std::min(nz, *src_end + 1);
}

namespace {
// Visits the interpolated gradients of slices [z_begin, z_end) (interpolated_normals' arguments), x
// fastest: emit(o, ga, gb, w) with the two source voxels' gradients and the weight of gb (w = 0 at a
// voxel slice, gb then unused).
template <class Emit>
void visit_interpolated_gradients(const Volume& src, int src_z0, int nz, int axis, int samples, int z_begin, int z_end,
                                  const char* who, Emit&& emit) {
  std::array<int, 3> dims = src.dims;
  if (axis != 2) dims = interpolated_dims(src.dims, axis, samples);
  const int nx = dims[0], ny = dims[1];
  const int n_axis = axis == 2 ? nz : src.dims[axis];
  size_t o = 0;
  for (int z = z_begin; z < z_end; ++z) {
    int za = z, zb = z;
    float wz = 0;
    if (axis == 2) {
      taps(z, samples, n_axis, &za, &zb, &wz);
      const int need0 = std::max(0, za - 1), need1 = std::min(nz - 1, zb + 1);
      if (need0 < src_z0 || need1 >= src_z0 + src.dims[2])
        throw std::invalid_argument(std::string(who) + ": the source slab does not hold the slices around " +
                                    std::to_string(z));
    }
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x, ++o) {
        int p0[3] = {x, y, za}, p1[3] = {x, y, zb};
        float w = wz;
        if (axis != 2) {
          int a, b;
          taps(axis == 0 ? x : y, samples, n_axis, &a, &b, &w);
          p0[axis] = a;
          p1[axis] = b;
        }
        const Vec3 ga = gradient_at(src, src_z0, nz, p0[0], p0[1], p0[2]);
        if (w == 0) {
          emit(o, ga, ga, 0.0f);
          continue;
        }
        emit(o, ga, gradient_at(src, src_z0, nz, p1[0], p1[1], p1[2]), w);
      }
  }
}

size_t interpolated_voxels(const Volume& src, int axis, int samples, int z_begin, int z_end) {
  std::array<int, 3> dims = src.dims;
  if (axis != 2) dims = interpolated_dims(src.dims, axis, samples);
  return size_t(dims[0]) * dims[1] * std::max(0, z_end - z_begin);
}
}  // namespace

std::vector<uint16_t> interpolated_normals(const Volume& src, int src_z0, int nz, int axis, int samples, int z_begin,
                                           int z_end) {
  std::vector<uint16_t> out(interpolated_voxels(src, axis, samples, z_begin, z_end));
  visit_interpolated_gradients(src, src_z0, nz, axis, samples, z_begin, z_end, "interpolated_normals",
                               [&](size_t o, const Vec3& ga, const Vec3& gb, float w) {
                                 // a voxel slice (w = 0): exactly compute_normals' code
                                 out[o] = w == 0 ? encode_normal(-1.0 * ga)
                                                 : encode_normal(-1.0 * (double(1 - w) * ga + double(w) * gb));
                               });
  return out;
}

std::vector<float> interpolated_gradient_magnitudes(const Volume& src, int src_z0, int nz, int axis, int samples,
                                                    int z_begin, int z_end) {
  std::vector<float> out(interpolated_voxels(src, axis, samples, z_begin, z_end));
  visit_interpolated_gradients(src, src_z0, nz, axis, samples, z_begin, z_end, "interpolated_gradient_magnitudes",
                               [&](size_t o, const Vec3& ga, const Vec3& gb, float w) {
                                 out[o] = float(w == 0 ? length(ga) : length(double(1 - w) * ga + double(w) * gb));
                               });
  return out;
}

std::vector<float> interpolated_gradient_magnitudes(const Volume& v, int samples) {
  const int axis = coarsest_axis(v.spacing);
  const int s = effective_slice_samples(v.spacing, samples);
  const int nz = interpolated_dims(v.dims, axis, s)[2];
  return interpolated_gradient_magnitudes(v, 0, v.dims[2], axis, s, 0, axis == 2 ? nz : v.dims[2]);
}

std::vector<uint16_t> interpolated_normals(const Volume& v, int samples) {
  const int axis = coarsest_axis(v.spacing);
  const int s = effective_slice_samples(v.spacing, samples);
  const int nz = interpolated_dims(v.dims, axis, s)[2];
  return interpolated_normals(v, 0, v.dims[2], axis, s, 0, axis == 2 ? nz : v.dims[2]);
}

}  // namespace sw
