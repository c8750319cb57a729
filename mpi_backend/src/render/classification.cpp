// classification.cpp: class quantisation, classification and shade tables, normals.
#include "render/classification.h"

#include <algorithm>
#include <cmath>

namespace sw {

uint16_t ClassQuantizer::index_of(float value) const {
  double x = (value - value_min) * classes_per_value;  // fractional class
  long idx = std::lround(x);
  if (idx < 0) idx = 0;
  if (idx >= count) idx = count - 1;
  return static_cast<uint16_t>(idx);
}

ClassQuantizer make_quantizer(const Volume& v) {
  ClassQuantizer q;
  double lo = v.value_range[0], hi = v.value_range[1];
  q.value_min = lo;
  double span = hi - lo;  // >= 0
  if (!(span > 0)) {
    q.count = 1;
    q.classes_per_value = 0;
    return q;
  }
  bool integer = v.dtype != ScalarType::f32;
  if (integer && span + 1 <= kMaxClasses) {
    // One class per integer value: classification is exact.
    q.count = static_cast<int>(span) + 1;
    q.classes_per_value = 1;
  } else {
    q.count = kMaxClasses;
    q.classes_per_value = (kMaxClasses - 1) / span;
  }
  return q;
}

ClassificationTable build_classification_table(const TransferFunction& tf, const Volume& v, const ClassQuantizer& q,
                                               bool shading_enabled) {
  ClassificationTable t;
  t.alpha.resize(q.count);
  t.rgb.resize(q.count);
  double lo = v.value_range[0], span = v.value_range[1] - v.value_range[0];
  for (int c = 0; c < q.count; ++c) {
    double value = q.value_of(c);  // scalar this class stands for
    double x = tf.domain == TfDomain::normalized ? (span > 0 ? (value - lo) / span : 0.0) : value;
    t.alpha[c] = static_cast<float>(std::clamp(tf.opacity_at(x), 0.0, 1.0));
    Vec3 col = tf.color_at(x);
    t.rgb[c] = {static_cast<float>(std::clamp(col.x, 0.0, 1.0)), static_cast<float>(std::clamp(col.y, 0.0, 1.0)),
                static_cast<float>(std::clamp(col.z, 0.0, 1.0))};
  }
  t.grey = tf.is_grey();
  t.shaded = shading_enabled;
  t.shading = tf.shading;
  return t;
}

std::vector<uint16_t> quantize_volume(const Volume& v, const ClassQuantizer& q) {
  std::vector<uint16_t> out(v.data.size());
  for (size_t n = 0; n < v.data.size(); ++n) out[n] = q.index_of(v.data[n]);
  return out;
}

uint16_t encode_normal(Vec3 n) {
  double l1 = std::fabs(n.x) + std::fabs(n.y) + std::fabs(n.z);
  if (!(l1 > 0) || !std::isfinite(l1)) return kNoNormal;
  double px = n.x / l1, py = n.y / l1;  // octahedral projection
  if (n.z < 0) {
    double ox = (1 - std::fabs(py)) * (px >= 0 ? 1 : -1);
    double oy = (1 - std::fabs(px)) * (py >= 0 ? 1 : -1);
    px = ox;
    py = oy;
  }
  constexpr int cells = (1 << kNormalBits) - 1;  // 127
  int ix = static_cast<int>(std::lround((px + 1) * 0.5 * cells));
  int iy = static_cast<int>(std::lround((py + 1) * 0.5 * cells));
  return static_cast<uint16_t>((iy << kNormalBits) | ix);
}

Vec3 decode_normal(uint16_t code) {
  if (code >= kNormalCount) return {0, 0, 0};
  constexpr int cells = (1 << kNormalBits) - 1;
  double px = (code & cells) * 2.0 / cells - 1;
  double py = (code >> kNormalBits) * 2.0 / cells - 1;
  double pz = 1 - std::fabs(px) - std::fabs(py);
  if (pz < 0) {
    double ox = (1 - std::fabs(py)) * (px >= 0 ? 1 : -1);
    double oy = (1 - std::fabs(px)) * (py >= 0 ? 1 : -1);
    px = ox;
    py = oy;
  }
  return normalize({px, py, pz});
}

std::vector<uint16_t> compute_normals(const Volume& v) { return compute_normals_slab(v, 0, v.dims[2], 0, v.dims[2]); }

std::vector<uint16_t> compute_normals_slab(const Volume& slab, int slab_z0, int nz, int z_begin, int z_end) {
  const int nx = slab.dims[0], ny = slab.dims[1];
  std::vector<uint16_t> out(size_t(nx) * ny * std::max(0, z_end - z_begin));
  // d/dx by central differences, one-sided at the volume's borders; divided
  // by the spacing so the gradient is in physical units. Positions are
  // global, so a rank's slab (with one halo slice each side) gets exactly
  // the normals the whole volume would.
  const auto diff = central_difference;
  const size_t sy = nx, sz = size_t(nx) * ny;
  size_t o = 0;
  for (int z = z_begin; z < z_end; ++z)
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x, ++o) {
        const float* p = &slab.data[slab.index(x, y, z - slab_z0)];
        Vec3 g{diff(p, x, nx, 1, slab.spacing.x), diff(p, y, ny, sy, slab.spacing.y),
               diff(p, z, nz, sz, slab.spacing.z)};
        // The surface normal points down the gradient (from dense to empty).
        out[o] = encode_normal(-1.0 * g);
      }
  return out;
}

void build_frame_tables(const ClassificationTable& t, double d, const Mat3& world_from_physical, FrameTables* out) {
  const size_t n = t.alpha.size();
  // One extra all-zero entry: the compositor reads transparent voxels as it.
  out->transparent_class = static_cast<uint16_t>(n);
  out->grey.assign(2 * (n + 1), 0.0f);
  out->rgba.assign(4 * (n + 1), 0.0f);
  for (size_t c = 0; c < n; ++c) {
    float a = corrected_alpha(t.alpha[c], d);  // Lacroute's opacity correction, safe form
    const auto& rgb = t.rgb[c];
    out->grey[2 * c + 0] = rgb[0] * a;
    out->grey[2 * c + 1] = a;
    out->rgba[4 * c + 0] = rgb[0] * a;
    out->rgba[4 * c + 1] = rgb[1] * a;
    out->rgba[4 * c + 2] = rgb[2] * a;
    out->rgba[4 * c + 3] = a;
  }
  out->shade.clear();
  if (!t.shaded) return;
  // Blinn-Phong, two-sided (a volume's iso-surfaces have no inside):
  //   diffuse factor = k_a + k_d * sum_l I_l |N.L_l|,  specular = k_s * sum_l I_l |N.H_l|^shininess
  // with N the voxel normal turned into eye space, V = +z (towards the viewer).
  const Shading& s = t.shading;
  struct EyeLight {
    Vec3 l, h;
    double intensity;
  };
  std::vector<EyeLight> lights;
  for (const Light& li : s.lights) {
    Vec3 l = normalize(li.direction);
    lights.push_back({l, normalize(l + Vec3{0, 0, 1}), li.intensity});
  }
  out->shade.resize(2 * (kNormalCount + 1));
  // Decoded directions are a constant of the encoding: computed once.
  static const std::vector<Vec3> directions = [] {
    std::vector<Vec3> d(kNormalCount);
    for (int code = 0; code < kNormalCount; ++code) d[code] = decode_normal(static_cast<uint16_t>(code));
    return d;
  }();
  const double e = s.shininess;
  const bool integer_power = e == std::floor(e) && e >= 0 && e <= 1024;
  const unsigned ei = integer_power ? static_cast<unsigned>(e) : 0;
  // x^e by repeated squaring for whole exponents (the common case): 16384
  // calls of pow per frame would cost more than compositing a small image.
  auto power = [&](double x) {
    if (!integer_power) return std::pow(x, e);
    double r = 1, b = x;
    for (unsigned n = ei; n; n >>= 1, b *= b)
      if (n & 1) r *= b;
    return r;
  };
  for (int code = 0; code < kNormalCount; ++code) {
    Vec3 nrm = world_from_physical * directions[code];
    double diff = s.ambient, spec = 0;
    for (const EyeLight& el : lights) {
      diff += s.diffuse * el.intensity * std::fabs(dot(nrm, el.l));
      spec += s.specular * el.intensity * power(std::fabs(dot(nrm, el.h)));
    }
    out->shade[2 * code + 0] = static_cast<float>(diff);
    out->shade[2 * code + 1] = static_cast<float>(spec);
  }
  // No gradient (homogeneous region): the unshaded colour.
  out->shade[2 * kNormalCount + 0] = 1.0f;
  out->shade[2 * kNormalCount + 1] = 0.0f;
}

}  // namespace sw
