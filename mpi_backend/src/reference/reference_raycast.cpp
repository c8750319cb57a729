// reference_raycast.cpp: the post-classified, trilinear, fine-step ray caster (see reference_raycast.h).
#include "reference/reference_raycast.h"

#include "render/classification.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <thread>

namespace sw {

namespace {

constexpr int kBrickShift = 3;  // bricks of 8^3 trilinear cells

Mat3 inverse(const Mat3& a) {
  const double det = determinant(a);
  Vec3 c0 = cross(a.row(1), a.row(2)), c1 = cross(a.row(2), a.row(0)), c2 = cross(a.row(0), a.row(1));
  Mat3 r;  // columns are the cross products / det
  for (int i = 0; i < 3; ++i) {
    r.m[i][0] = c0[i] / det;
    r.m[i][1] = c1[i] / det;
    r.m[i][2] = c2[i] / det;
  }
  return r;
}

// Largest opacity the transfer function gives any value in [lo, hi] (its domain):
// piecewise linear, so the maximum is at an end or at a point inside.
double max_opacity_over(const TransferFunction& tf, double lo, double hi) {
  double m = std::max(tf.opacity_at(lo), tf.opacity_at(hi));
  for (const OpacityPoint& p : tf.opacity)
    if (p.value >= lo && p.value <= hi) m = std::max(m, p.alpha);
  return std::clamp(m, 0.0, 1.0);
}

// Trilinear cell of a coordinate already clamped to [0, n-1]: index and fraction.
inline void cell_of(double p, int n, int* i, double* f) {
  int c = static_cast<int>(p);  // p >= 0
  if (c > n - 2) c = std::max(0, n - 2);
  *i = c;
  *f = n > 1 ? p - c : 0.0;
}

}  // namespace

ReferenceRaycaster::ReferenceRaycaster(std::shared_ptr<const Volume> volume, const TransferFunction& tf)
    : volume_(std::move(volume)), tf_(tf) {
  const Volume& v = *volume_;
  const double lo = v.value_range[0], span = v.value_range[1] - v.value_range[0];
  auto domain = [&](double s) {
    return tf_.domain == TfDomain::normalized ? (span > 0 ? (s - lo) / span : 0.0) : s;
  };
  // Brick b along an axis covers cells [8b, 8b + 8), i.e. voxels [8b, 8b + 8] (clamped).
  for (int a = 0; a < 3; ++a) bricks_[a] = std::max(1, ((std::max(1, v.dims[a] - 1)) + 7) >> kBrickShift);
  brick_empty_.assign(size_t(bricks_[0]) * bricks_[1] * bricks_[2], 0);
  for (int bz = 0; bz < bricks_[2]; ++bz)
    for (int by = 0; by < bricks_[1]; ++by)
      for (int bx = 0; bx < bricks_[0]; ++bx) {
        float mn = std::numeric_limits<float>::max(), mx = std::numeric_limits<float>::lowest();
        const int x1 = std::min(v.dims[0] - 1, (bx + 1) << kBrickShift);
        const int y1 = std::min(v.dims[1] - 1, (by + 1) << kBrickShift);
        const int z1 = std::min(v.dims[2] - 1, (bz + 1) << kBrickShift);
        for (int z = bz << kBrickShift; z <= z1; ++z)
          for (int y = by << kBrickShift; y <= y1; ++y)
            for (int x = bx << kBrickShift; x <= x1; ++x) {
              const float s = v.data[v.index(x, y, z)];
              mn = std::min(mn, s);
              mx = std::max(mx, s);
            }
        brick_empty_[(size_t(bz) * bricks_[1] + by) * bricks_[0] + bx] =
            max_opacity_over(tf_, domain(mn), domain(mx)) <= 0;
      }
}

void ReferenceRaycaster::ensure_gradients() {
  if (!gradient_.empty()) return;
  const Volume& v = *volume_;
  const int nx = v.dims[0], ny = v.dims[1], nz = v.dims[2];
  gradient_.resize(v.voxel_count() * 3);
  // Central differences in physical units, one-sided at the borders (as compute_normals).
  const auto diff = central_difference;
  const size_t sy = nx, sz = size_t(nx) * ny;
  size_t o = 0;
  for (int z = 0; z < nz; ++z)
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x, ++o) {
        const float* p = &v.data[o];
        gradient_[3 * o + 0] = static_cast<float>(diff(p, x, nx, 1, v.spacing.x));
        gradient_[3 * o + 1] = static_cast<float>(diff(p, y, ny, sy, v.spacing.y));
        gradient_[3 * o + 2] = static_cast<float>(diff(p, z, nz, sz, v.spacing.z));
      }
}

Image ReferenceRaycaster::render(const View& view, const ReferenceOptions& opt, ReferenceStats* stats) {
  validate_view(view);
  if (!(opt.step > 0) || !std::isfinite(opt.step)) throw std::invalid_argument("step must be finite and > 0");
  const auto t0 = std::chrono::steady_clock::now();
  const Volume& vol = *volume_;
  const bool shaded = opt.shading.value_or(tf_.shading.enabled);
  if (shaded) ensure_gradients();
  const std::array<int, 3> n = vol.dims;
  const double s_min = std::min({vol.spacing.x, vol.spacing.y, vol.spacing.z});
  const double step_world = opt.step * s_min;

  // voxel = Linv * ((c, r, depth) - offset): a ray is p0 + t * dv, t = depth (world units, + towards the camera).
  const Affine3 ifv = image_from_voxel(view, n, vol.spacing);
  const Mat3 linv = inverse(ifv.linear);
  const Vec3 dv = linv.col(2);
  const Mat3 world_from_physical = view.world_from_volume_rotation();

  const double lo = vol.value_range[0], span = vol.value_range[1] - vol.value_range[0];
  const bool normalized = tf_.domain == TfDomain::normalized;

  // Lights in eye space, as build_frame_tables.
  struct EyeLight {
    Vec3 l, h;
    double intensity;
  };
  std::vector<EyeLight> lights;
  const Shading& sh = tf_.shading;
  for (const Light& li : sh.lights) {
    Vec3 l = normalize(li.direction);
    lights.push_back({l, normalize(l + Vec3{0, 0, 1}), li.intensity});
  }

  Image out(view.width, view.height);
  std::atomic<int> next_row{0};
  std::atomic<uint64_t> n_rays{0}, n_steps{0}, n_samples{0};
  const size_t sy = n[0], sz = size_t(n[0]) * n[1];

  auto worker = [&] {
    uint64_t rays = 0, steps = 0, samples = 0;
    for (int r; (r = next_row.fetch_add(1)) < view.height;) {
      for (int c = 0; c < view.width; ++c) {
        const Vec3 p0 = linv * (Vec3{c + 0.5, r + 0.5, 0.0} - ifv.offset);
        // Slab intersection with the box [-0.5, n - 0.5] per voxel axis.
        double t_lo = -std::numeric_limits<double>::infinity(), t_hi = std::numeric_limits<double>::infinity();
        bool miss = false;
        for (int a = 0; a < 3 && !miss; ++a) {
          const double b0 = -0.5, b1 = n[a] - 0.5;
          if (dv[a] == 0) {
            miss = p0[a] < b0 || p0[a] > b1;
          } else {
            double ta = (b0 - p0[a]) / dv[a], tb = (b1 - p0[a]) / dv[a];
            if (ta > tb) std::swap(ta, tb);
            t_lo = std::max(t_lo, ta);
            t_hi = std::min(t_hi, tb);
          }
        }
        if (miss || !(t_hi > t_lo)) continue;
        ++rays;
        const double len = t_hi - t_lo;
        const long m_steps = std::max(1L, static_cast<long>(std::ceil(len / step_world - 1e-9)));
        const double h = len / m_steps;  // <= step_world; equal steps fill the segment exactly
        const double d = h / s_min;       // sample length in reference lengths
        steps += m_steps;
        double acc[3] = {0, 0, 0}, T = 1;
        for (long m = 0; m < m_steps; ++m) {
          const double t = t_hi - (m + 0.5) * h;  // front to back: depth decreasing
          const Vec3 p = p0 + t * dv;
          int ix[3];
          double fx[3];
          for (int a = 0; a < 3; ++a) cell_of(std::clamp(p[a], 0.0, double(n[a] - 1)), n[a], &ix[a], &fx[a]);
          if (brick_empty_[(size_t(ix[2] >> kBrickShift) * bricks_[1] + (ix[1] >> kBrickShift)) * bricks_[0] +
                           (ix[0] >> kBrickShift)])
            continue;
          ++samples;
          const int dx = n[0] > 1 ? 1 : 0, dy = n[1] > 1 ? 1 : 0, dz = n[2] > 1 ? 1 : 0;
          const size_t base = size_t(ix[2]) * sz + size_t(ix[1]) * sy + ix[0];
          const size_t o[8] = {base,
                               base + dx,
                               base + dy * sy,
                               base + dy * sy + dx,
                               base + dz * sz,
                               base + dz * sz + dx,
                               base + dz * sz + dy * sy,
                               base + dz * sz + dy * sy + dx};
          const double wx = fx[0], wy = fx[1], wz = fx[2];
          const double w[8] = {(1 - wx) * (1 - wy) * (1 - wz), wx * (1 - wy) * (1 - wz), (1 - wx) * wy * (1 - wz),
                               wx * wy * (1 - wz),             (1 - wx) * (1 - wy) * wz, wx * (1 - wy) * wz,
                               (1 - wx) * wy * wz,             wx * wy * wz};
          double s = 0;
          for (int q = 0; q < 8; ++q) s += w[q] * vol.data[o[q]];
          const double x = normalized ? (span > 0 ? (s - lo) / span : 0.0) : s;
          const double alpha = std::clamp(tf_.opacity_at(x), 0.0, 1.0);
          if (!(alpha > 0)) continue;
          const double a_h = alpha >= 1 ? 1.0 : -std::expm1(d * std::log1p(-alpha));
          const Vec3 col = tf_.color_at(x);
          const double rgb[3] = {std::clamp(col.x, 0.0, 1.0), std::clamp(col.y, 0.0, 1.0),
                                 std::clamp(col.z, 0.0, 1.0)};
          double diffuse = 1, specular = 0;
          if (shaded) {
            Vec3 g{0, 0, 0};
            for (int q = 0; q < 8; ++q) {
              const float* gq = &gradient_[3 * o[q]];
              g = g + w[q] * Vec3{gq[0], gq[1], gq[2]};
            }
            const double gl = length(g);
            if (gl > 0) {
              // The surface normal points down the gradient; turned into eye space.
              const Vec3 nrm = world_from_physical * ((-1.0 / gl) * g);
              diffuse = sh.ambient;
              for (const EyeLight& el : lights) {
                diffuse += sh.diffuse * el.intensity * std::fabs(dot(nrm, el.l));
                specular += sh.specular * el.intensity * std::pow(std::fabs(dot(nrm, el.h)), sh.shininess);
              }
            }
          }
          for (int ch = 0; ch < 3; ++ch) acc[ch] += T * a_h * (rgb[ch] * diffuse + specular);
          T *= 1 - a_h;
          if (T == 0) break;  // exactly opaque: nothing behind can show
        }
        float* px = out.pixel(c, r);
        for (int ch = 0; ch < 3; ++ch) px[ch] = static_cast<float>(acc[ch]);
        px[3] = static_cast<float>(1 - T);
      }
    }
    n_rays += rays;
    n_steps += steps;
    n_samples += samples;
  };

  int threads = opt.threads > 0 ? opt.threads : static_cast<int>(std::thread::hardware_concurrency());
  threads = std::clamp(threads, 1, std::max(1, view.height));
  std::vector<std::thread> pool;
  for (int q = 1; q < threads; ++q) pool.emplace_back(worker);
  worker();
  for (std::thread& th : pool) th.join();

  if (stats) {
    stats->ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    stats->rays = n_rays;
    stats->steps = n_steps;
    stats->samples = n_samples;
  }
  return out;
}

Image reference_raycast(const Volume& volume, const TransferFunction& tf, const View& view,
                        const ReferenceOptions& options, ReferenceStats* stats) {
  // Non-owning: the caller's volume outlives this call.
  ReferenceRaycaster rc(std::shared_ptr<const Volume>(&volume, [](const Volume*) {}), tf);
  return rc.render(view, options, stats);
}

}  // namespace sw
