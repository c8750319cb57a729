// blend.cpp: the blend mode registry, each mode's encoding visibility and fetch tables, and the
// classification of projected images.
#include "render/blend.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace sw {

const std::vector<std::string>& blend_mode_names() {
  static const std::vector<std::string> names = {"composite", "mip", "minip", "average"};  // enum order
  return names;
}

const char* blend_mode_name(BlendMode m) { return blend_mode_names().at(static_cast<size_t>(m)).c_str(); }

BlendMode blend_mode_from_name(const std::string& name) {
  const auto& names = blend_mode_names();
  for (size_t n = 0; n < names.size(); ++n)
    if (names[n] == name) return static_cast<BlendMode>(n);
  std::string list;
  for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
  throw std::invalid_argument("unknown blend mode '" + name + "' (one of: " + list + ")");
}

VoxelVisibility blend_visibility(BlendMode m, const std::vector<float>& alpha, float min_opacity) {
  VoxelVisibility v;
  if (m == BlendMode::composite) {
    v.alpha = alpha;
    v.min_opacity = min_opacity;
    return v;
  }
  const int n = static_cast<int>(alpha.size());
  v.alpha.assign(n, 1.0f);  // average: every voxel counts
  v.min_opacity = 0;
  if (m == BlendMode::average) return v;
  // mip keeps classes from the first visible one up, minip up to the last one.
  int first = n, last = -1;
  for (int c = 0; c < n; ++c)
    if (alpha[c] > min_opacity) {
      first = std::min(first, c);
      last = c;
    }
  for (int c = 0; c < n; ++c) v.alpha[c] = (m == BlendMode::mip ? c >= first : c <= last) ? 1.0f : 0.0f;
  v.keep_footprint = true;
  return v;
}

namespace {

// Value classes of a table (a table built by hand has no value_* lists: every class is one).
int value_classes(const ClassificationTable& t) {
  return t.value_count > 0 ? t.value_count : static_cast<int>(t.alpha.size());
}
const std::vector<float>& value_alpha(const ClassificationTable& t) {
  return t.value_count > 0 ? t.value_alpha : t.alpha;
}
const std::vector<std::array<float, 3>>& value_rgb(const ClassificationTable& t) {
  return t.value_count > 0 ? t.value_rgb : t.rgb;
}

}  // namespace

VoxelVisibility blend_visibility(BlendMode m, const ClassificationTable& t, float min_opacity) {
  if (!is_projection(m)) return blend_visibility(m, t.alpha, min_opacity);
  VoxelVisibility v = blend_visibility(m, value_alpha(t), min_opacity);  // per value class
  const size_t nv = v.alpha.size(), n = t.alpha.size();
  if (n != nv) {  // gradient bins: class c is value class c % nv
    std::vector<float> all(n);
    for (size_t c = 0; c < n; ++c) all[c] = v.alpha[c % nv];
    v.alpha = std::move(all);
  }
  return v;
}

void build_projection_tables(BlendMode m, const ClassificationTable& t, FrameTables* out) {
  // n classes of the encoding, class c standing for value class c % nv; axis: the value classes' positions
  // on a linear value axis (empty: the class index).
  const int n = static_cast<int>(t.alpha.size()), nv = value_classes(t);
  const std::vector<float>& axis = t.value_axis;
  out->transparent_class = static_cast<uint16_t>(n);
  out->grey.assign(2 * (size_t(n) + 1), 0.0f);  // the transparent class stays zero: no sample
  out->rgba.clear();
  out->shade.clear();
  for (int c = 0; c < n; ++c) {
    float* e = &out->grey[2 * size_t(c)];
    const int vc = c % nv;  // value class
    switch (m) {
      case BlendMode::mip: e[0] = e[1] = float(vc + 1); break;
      case BlendMode::minip: e[0] = e[1] = float(nv - vc); break;
      case BlendMode::average: e[0] = axis.empty() ? float(vc) : axis[vc], e[1] = 1.0f; break;
      case BlendMode::composite: throw std::invalid_argument("build_projection_tables: composite has no projection");
    }
  }
}

float blend_ert(BlendMode m, float requested, int class_count) {
  switch (m) {
    case BlendMode::composite: return requested;
    case BlendMode::mip:
    case BlendMode::minip: return float(class_count);  // the largest class's value: classify_projection clamps there
    case BlendMode::average: break;
  }
  return std::numeric_limits<float>::infinity();
}

namespace {

template <int C>
void classify_impl(const Projection& p, const IntermediateImage& in, IntermediateImage* out) {
  const ClassificationTable& t = *p.table;
  const int n = value_classes(t);
  const std::vector<float>& alpha = value_alpha(t);
  const std::vector<std::array<float, 3>>& rgb = value_rgb(t);
  const std::vector<float>& axis = t.value_axis;  // average over placed classes: back from the value axis
  // Per value class: straight colour and opacity, the classes at or below min_opacity transparent.
  std::vector<float> entry(size_t(n) * 4);
  for (int c = 0; c < n; ++c) {
    entry[4 * size_t(c) + 0] = rgb[c][0];
    entry[4 * size_t(c) + 1] = rgb[c][1];
    entry[4 * size_t(c) + 2] = rgb[c][2];
    entry[4 * size_t(c) + 3] = alpha[c] > p.min_opacity ? alpha[c] : 0.0f;
  }
  const float top = float(n - 1);
  const size_t pixels = size_t(in.width) * in.height;
  const float* s = in.pixels.data();
  float* d = out->pixels.data();
  for (size_t q = 0; q < pixels; ++q, s += 2, d += C) {
    float x;  // class coordinate
    if (!(s[1] > 0.0f)) {
      for (int c = 0; c < C; ++c) d[c] = 0.0f;  // no sample
      continue;
    }
    switch (p.mode) {
      case BlendMode::mip: x = s[1] - 1.0f; break;
      case BlendMode::minip: x = float(n) - s[1]; break;
      default:
        x = s[0] / s[1];
        if (!axis.empty()) {  // the class pair around the mean value, and where the value lies between them
          const float u = std::clamp(x, axis.front(), axis.back());
          const size_t hi = std::clamp<size_t>(std::upper_bound(axis.begin(), axis.end(), u) - axis.begin(), 1,
                                               axis.size() - 1);
          const float width = axis[hi] - axis[hi - 1];
          x = float(hi - 1) + (width > 0 ? (u - axis[hi - 1]) / width : 0.0f);
        }
        break;
    }
    x = std::clamp(x, 0.0f, top);
    const int c0 = static_cast<int>(x);  // floor: x >= 0
    const int c1 = std::min(c0 + 1, n - 1);
    const float w = x - float(c0);
    const float* e0 = &entry[4 * size_t(c0)];
    const float* e1 = &entry[4 * size_t(c1)];
    float v[4];
    for (int c = 0; c < 4; ++c) v[c] = e0[c] + w * (e1[c] - e0[c]);
    const float a = v[3];
    if (C == 2) {
      d[0] = v[0] * a;
      d[1] = a;
    } else {
      d[0] = v[0] * a;
      d[1] = v[1] * a;
      d[2] = v[2] * a;
      d[3] = a;
    }
  }
}

}  // namespace

void classify_projection(const Projection& p, const IntermediateImage& projected, IntermediateImage* out) {
  if (!is_projection(p.mode) || !p.table) throw std::invalid_argument("classify_projection: not a projection mode");
  if (projected.channels != 2) throw std::invalid_argument("classify_projection: a projected image has 2 channels");
  const int C = p.table->grey ? 2 : 4;
  out->u0 = projected.u0;
  out->v0 = projected.v0;
  out->width = projected.width;
  out->height = projected.height;
  out->channels = C;
  out->pixels.resize(size_t(projected.width) * projected.height * C);  // every pixel written below
  out->open_bits.clear();                                              // colours only: no compositing follows
  if (C == 2)
    classify_impl<2>(p, projected, out);
  else
    classify_impl<4>(p, projected, out);
}

}  // namespace sw
