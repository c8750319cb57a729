// classification.cpp: class quantisation, classification and shade tables, normals.
#include "render/classification.h"

#include <algorithm>
#include <cmath>

namespace sw {

uint16_t ClassQuantizer::index_of(float value) const {
  if (values.empty()) {
    double x = (value - value_min) * classes_per_value;  // fractional class
    long idx = std::lround(x);
    if (idx < 0) idx = 0;
    if (idx >= value_count) idx = value_count - 1;
    return static_cast<uint16_t>(idx);
  }
  // Placed classes: the nearest one (the lower on a tie), found in the lookup cell's classes.
  const double v = value;
  const int cells = static_cast<int>(lut.size()) - 1;
  const int cell = std::clamp(static_cast<int>((v - value_min) * lut_per_value), 0, cells - 1);
  auto at = std::lower_bound(values.begin() + lut[cell], values.begin() + lut[cell + 1], v);  // first >= v
  size_t idx = static_cast<size_t>(at - values.begin());
  if (idx == values.size() || (idx > 0 && v - values[idx - 1] <= values[idx] - v)) --idx;
  return static_cast<uint16_t>(idx);
}

uint16_t ClassQuantizer::index_of(float value, double gradient) const {
  const uint16_t vc = index_of(value);
  if (gradients.empty()) return vc;
  const double g = gradient_max > 0 ? gradient / gradient_max : 0.0;  // normalized magnitude
  auto at = std::lower_bound(gradients.begin(), gradients.end(), g);
  size_t bin = static_cast<size_t>(at - gradients.begin());
  if (bin == gradients.size() || (bin > 0 && g - gradients[bin - 1] <= gradients[bin] - g)) --bin;
  return static_cast<uint16_t>(vc + value_count * bin);
}

double ClassQuantizer::value_of(int index) const {
  const int vc = index % value_count;
  if (!values.empty()) return values[vc];
  return value_min + (classes_per_value > 0 ? vc / classes_per_value : 0.0);
}

double ClassQuantizer::gradient_of(int index) const {
  return gradients.empty() ? 0.0 : gradients[index / value_count];
}

bool ClassQuantizer::operator==(const ClassQuantizer& o) const {
  return value_min == o.value_min && classes_per_value == o.classes_per_value && value_count == o.value_count &&
         count == o.count && values == o.values && gradients == o.gradients && gradient_max == o.gradient_max;
}

ClassQuantizer make_quantizer(const Volume& v) {
  ClassQuantizer q;
  double lo = v.value_range[0], hi = v.value_range[1];
  q.value_min = lo;
  double span = hi - lo;  // >= 0
  if (!(span > 0)) {
    q.count = q.value_count = 1;
    q.classes_per_value = 0;
    return q;
  }
  bool integer = v.dtype != ScalarType::f32;
  if (integer && span + 1 <= kMaxClasses) {
    // One class per integer value: classification is exact.
    q.value_count = static_cast<int>(span) + 1;
    q.classes_per_value = 1;
  } else {
    q.value_count = kMaxClasses;
    q.classes_per_value = (kMaxClasses - 1) / span;
  }
  q.count = q.value_count;
  return q;
}

std::vector<double> place_classes(double lo, double hi, bool integer, std::vector<double> breakpoints,
                                  const std::vector<double>& steps, int budget,
                                  const std::function<double(double, double)>& variation) {
  std::vector<double> pts{lo, hi};
  auto add = [&](double b) {
    if (!(b >= lo && b <= hi)) return;  // outside the data the function only continues a segment inside it
    if (!integer) return pts.push_back(b);
    pts.push_back(std::floor(b));
    pts.push_back(std::ceil(b));
  };
  for (double b : breakpoints) add(b);
  // A step's left-hand value: the class just below it (the one at it takes the right-hand value).
  for (double b : steps) add(integer ? std::ceil(b) - 1 : std::nextafter(b, -INFINITY));
  std::sort(pts.begin(), pts.end());
  pts.erase(std::unique(pts.begin(), pts.end()), pts.end());
  if (static_cast<int>(pts.size()) > budget) {  // more breakpoints than classes: an even subset, ends kept
    std::vector<double> kept;
    for (int n = 0; n < budget; ++n) kept.push_back(pts[size_t(double(n) * (pts.size() - 1) / (budget - 1) + 0.5)]);
    pts = std::move(kept);
  }
  // Greedy minimax allocation: each point goes where the largest table error is.
  struct Segment {
    double weight;  // variation along it
    int inside;     // points placed inside
    int cap;        // points that fit inside (integer data: the integers strictly between the ends)
  };
  std::vector<Segment> seg(pts.size() - 1);
  auto error = [&](size_t s) { return seg[s].weight / (seg[s].inside + 1); };
  auto cmp = [&](size_t a, size_t b) { return error(a) < error(b); };
  std::vector<size_t> heap;
  for (size_t s = 0; s + 1 < pts.size(); ++s) {
    const double gap = pts[s + 1] - pts[s];
    seg[s] = {variation(pts[s], pts[s + 1]), 0, integer ? static_cast<int>(std::min(gap - 1, 1e9)) : budget};
    if (seg[s].weight > 0 && seg[s].cap > 0) heap.push_back(s);
  }
  std::make_heap(heap.begin(), heap.end(), cmp);
  for (int left = budget - static_cast<int>(pts.size()); left > 0 && !heap.empty(); --left) {
    std::pop_heap(heap.begin(), heap.end(), cmp);
    const size_t s = heap.back();
    if (++seg[s].inside < seg[s].cap) std::push_heap(heap.begin(), heap.end(), cmp);
    else heap.pop_back();
  }
  const size_t ends = pts.size();
  for (size_t s = 0; s + 1 < ends; ++s)
    for (int t = 1; t <= seg[s].inside; ++t) {
      const double x = pts[s] + (pts[s + 1] - pts[s]) * t / (seg[s].inside + 1);
      pts.push_back(integer ? std::round(x) : x);
    }
  std::sort(pts.begin(), pts.end());
  pts.erase(std::unique(pts.begin(), pts.end()), pts.end());
  return pts;
}

namespace {

// Values of a point list at which it steps (two points with the same value).
template <class Point>
void collect_breakpoints(const std::vector<Point>& points, const std::function<double(double)>& to_data,
                         std::vector<double>* breakpoints, std::vector<double>* steps) {
  for (size_t i = 0; i < points.size(); ++i) {
    breakpoints->push_back(to_data(points[i].value));
    if (i > 0 && points[i].value == points[i - 1].value) steps->push_back(to_data(points[i].value));
  }
}

// How much f changes over (a, b), where f is linear inside (a and b consecutive
// breakpoints); the ends are read from inside, so a step at either end does not count.
double linear_change(const std::function<double(double)>& f, double a, double b) {
  const double m = f(0.5 * (a + b)), left = 2 * f(0.75 * a + 0.25 * b) - m, right = 2 * f(0.25 * a + 0.75 * b) - m;
  return std::fabs(right - left);
}

}  // namespace

ClassQuantizer make_quantizer(const Volume& v, const TransferFunction& tf, double gradient_max) {
  ClassQuantizer q = make_quantizer(v);
  const double lo = v.value_range[0], hi = v.value_range[1], span = hi - lo;
  const bool integer = v.dtype != ScalarType::f32;
  const bool exact = !(span > 0) || (integer && span + 1 <= kMaxClasses);
  if (!exact) {
    const bool normalized = tf.domain == TfDomain::normalized;
    auto to_data = [&](double x) { return normalized ? lo + x * span : x; };
    auto to_tf = [&](double value) { return normalized ? (value - lo) / span : value; };
    std::vector<double> breakpoints, steps;
    collect_breakpoints(tf.opacity, to_data, &breakpoints, &steps);
    collect_breakpoints(tf.color, to_data, &breakpoints, &steps);
    auto variation = [&](double a, double b) {
      double change = linear_change([&](double x) { return std::clamp(tf.opacity_at(to_tf(x)), 0.0, 1.0); }, a, b);
      for (int c = 0; c < 3; ++c)
        change += linear_change([&](double x) { return tf.color_at(to_tf(x))[c]; }, a, b) / 3;
      return change;
    };
    q.values = place_classes(lo, hi, integer, breakpoints, steps, kMaxClasses, variation);
    q.value_count = static_cast<int>(q.values.size());
    // Lookup cells: about four classes per cell on average.
    const int cells = std::max(1, 4 * q.value_count);
    q.lut_per_value = cells / span;
    q.lut.resize(cells + 1);
    for (int c = 0; c <= cells; ++c)
      q.lut[c] = static_cast<uint16_t>(
          std::lower_bound(q.values.begin(), q.values.end(), lo + c / q.lut_per_value) - q.values.begin());
    q.lut[cells] = static_cast<uint16_t>(q.value_count);
  }
  if (!tf.gradient_opacity.empty()) {
    std::vector<double> breakpoints, steps;
    collect_breakpoints(tf.gradient_opacity, [](double g) { return g; }, &breakpoints, &steps);
    const int budget = std::min(kMaxGradientBins, 65535 / q.value_count);
    q.gradients = place_classes(0, 1, false, breakpoints, steps, budget, [&](double a, double b) {
      return linear_change([&](double g) { return std::clamp(tf.gradient_factor_at(g), 0.0, 1.0); }, a, b);
    });
    q.gradient_max = gradient_max;
  }
  q.count = q.value_count * std::max<int>(1, static_cast<int>(q.gradients.size()));
  return q;
}

ClassificationTable build_classification_table(const TransferFunction& tf, const Volume& v, const ClassQuantizer& q,
                                               bool shading_enabled) {
  ClassificationTable t;
  t.alpha.resize(q.count);
  t.rgb.resize(q.count);
  double lo = v.value_range[0], span = v.value_range[1] - v.value_range[0];
  // The projections' value classes (classification.h): class c < value_count is value class c in
  // gradient bin 0, so its evaluation before the gradient factor is theirs.
  t.value_count = q.value_count;
  t.value_alpha.resize(q.value_count);
  t.value_rgb.resize(q.value_count);
  for (int c = 0; c < q.count; ++c) {
    double value = q.value_of(c);  // scalar this class stands for
    double x = tf.domain == TfDomain::normalized ? (span > 0 ? (value - lo) / span : 0.0) : value;
    double alpha = std::clamp(tf.opacity_at(x), 0.0, 1.0);
    Vec3 col = tf.color_at(x);
    t.rgb[c] = {static_cast<float>(std::clamp(col.x, 0.0, 1.0)), static_cast<float>(std::clamp(col.y, 0.0, 1.0)),
                static_cast<float>(std::clamp(col.z, 0.0, 1.0))};
    if (c < q.value_count) t.value_alpha[c] = static_cast<float>(alpha), t.value_rgb[c] = t.rgb[c];
    // Gradient opacity multiplies (a factor of 1 leaves alpha as it is, bit for bit).
    if (q.has_gradient()) alpha *= std::clamp(tf.gradient_factor_at(q.gradient_of(c)), 0.0, 1.0);
    t.alpha[c] = static_cast<float>(alpha);
  }
  if (!q.values.empty() && q.value_count > 1) {
    const double first = q.values.front(), width = q.values.back() - q.values.front();
    t.value_axis.resize(q.value_count);
    for (int c = 0; c < q.value_count; ++c)
      t.value_axis[c] = static_cast<float>((q.values[c] - first) / width * (q.value_count - 1));
  }
  t.grey = tf.is_grey();
  t.shaded = shading_enabled;
  t.shading = tf.shading;
  return t;
}

std::vector<uint16_t> quantize_volume(const Volume& v, const ClassQuantizer& q) {
  return quantize_slab(v, 0, v.dims[2], 0, v.dims[2], q);
}

std::vector<uint16_t> quantize_slab(const Volume& slab, int slab_z0, int nz, int z_begin, int z_end,
                                    const ClassQuantizer& q) {
  const int nx = slab.dims[0], ny = slab.dims[1];
  std::vector<uint16_t> out(size_t(nx) * ny * std::max(0, z_end - z_begin));
  const float* src = slab.data.data() + slab.index(0, 0, z_begin - slab_z0);
  if (!q.has_gradient()) {
    for (size_t n = 0; n < out.size(); ++n) out[n] = q.index_of(src[n]);
    return out;
  }
  size_t o = 0;
  for (int z = z_begin; z < z_end; ++z)
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x, ++o) out[o] = q.index_of(src[o], length(gradient_at(slab, slab_z0, nz, x, y, z)));
  return out;
}

double max_gradient_slab(const Volume& slab, int slab_z0, int nz, int z_begin, int z_end) {
  double m = 0;
  for (int z = z_begin; z < z_end; ++z)
    for (int y = 0; y < slab.dims[1]; ++y)
      for (int x = 0; x < slab.dims[0]; ++x) m = std::max(m, length(gradient_at(slab, slab_z0, nz, x, y, z)));
  return m;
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
  size_t o = 0;
  for (int z = z_begin; z < z_end; ++z)
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x, ++o)
        // The surface normal points down the gradient (from dense to empty).
        out[o] = encode_normal(-1.0 * gradient_at(slab, slab_z0, nz, x, y, z));
  return out;
}

std::vector<float> gradient_magnitudes(const Volume& v) {
  const int nx = v.dims[0], ny = v.dims[1], nz = v.dims[2];
  std::vector<float> out(v.voxel_count());
  size_t o = 0;
  for (int z = 0; z < nz; ++z)
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x, ++o) out[o] = float(length(gradient_at(v, 0, nz, x, y, z)));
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
  out->lit = false;
  if (!t.shaded) return;
  out->lit = true;
  out->world_from_physical = world_from_physical;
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
  // Decoded directions are a constant of the encoding: computed once, one
  // array per coordinate so the loops below run kNormalCount lanes wide.
  struct Directions {
    std::vector<double> x, y, z;
  };
  static const Directions directions = [] {
    Directions d{std::vector<double>(kNormalCount), std::vector<double>(kNormalCount), std::vector<double>(kNormalCount)};
    for (int code = 0; code < kNormalCount; ++code) {
      const Vec3 n = decode_normal(static_cast<uint16_t>(code));
      d.x[code] = n.x, d.y[code] = n.y, d.z[code] = n.z;
    }
    return d;
  }();
  const double e = s.shininess;
  const bool integer_power = e == std::floor(e) && e >= 0 && e <= 1024;
  // Per view this table is a frame's fixed cost (16384 normals): each block of
  // normals goes through loops with no call or branch per normal, so the
  // compiler runs them in vector lanes, over arrays that stay in L1 (x^e by
  // repeated squaring for whole exponents, the common case: a call of pow per
  // normal would cost more than compositing a small image).
  constexpr int kBlock = 256;
  static_assert(kNormalCount % kBlock == 0, "whole blocks of normals");
  const auto& m = world_from_physical.m;  // normal in eye space = world_from_physical * direction
  for (int c0 = 0; c0 < kNormalCount; c0 += kBlock) {
    alignas(64) double nx[kBlock], ny[kBlock], nz[kBlock], diff[kBlock], spec[kBlock], power[kBlock], base[kBlock];
    const double* __restrict dx = directions.x.data() + c0;
    const double* __restrict dy = directions.y.data() + c0;
    const double* __restrict dz = directions.z.data() + c0;
    for (int c = 0; c < kBlock; ++c) {
      nx[c] = m[0][0] * dx[c] + m[0][1] * dy[c] + m[0][2] * dz[c];
      ny[c] = m[1][0] * dx[c] + m[1][1] * dy[c] + m[1][2] * dz[c];
      nz[c] = m[2][0] * dx[c] + m[2][1] * dy[c] + m[2][2] * dz[c];
      diff[c] = s.ambient;
      spec[c] = 0;
    }
    for (const EyeLight& el : lights) {
      const double kd = s.diffuse * el.intensity, ks = s.specular * el.intensity;
      for (int c = 0; c < kBlock; ++c) {
        diff[c] += kd * std::fabs(nx[c] * el.l.x + ny[c] * el.l.y + nz[c] * el.l.z);
        base[c] = std::fabs(nx[c] * el.h.x + ny[c] * el.h.y + nz[c] * el.h.z);  // |N.H|
        power[c] = 1;
      }
      if (integer_power) {
        for (unsigned n = static_cast<unsigned>(e); n; n >>= 1) {
          if (n & 1)
            for (int c = 0; c < kBlock; ++c) power[c] *= base[c];
          for (int c = 0; c < kBlock; ++c) base[c] *= base[c];
        }
      } else {
        for (int c = 0; c < kBlock; ++c) power[c] = std::pow(base[c], e);
      }
      for (int c = 0; c < kBlock; ++c) spec[c] += ks * power[c];
    }
    float* __restrict o = out->shade.data() + 2 * c0;
    for (int c = 0; c < kBlock; ++c) {
      o[2 * c + 0] = static_cast<float>(diff[c]);
      o[2 * c + 1] = static_cast<float>(spec[c]);
    }
  }
  // No gradient (homogeneous region): the unshaded colour.
  out->shade[2 * kNormalCount + 0] = 1.0f;
  out->shade[2 * kNormalCount + 1] = 0.0f;
}

}  // namespace sw
