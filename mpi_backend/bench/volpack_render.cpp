// volpack_render.cpp: classification, lookup shader and camera for VolPack (see volpack_render.h).
#include "volpack_render.h"

#include <volpack.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>
#include <string>

#include "render/classification.h"
#include "view/factorization.h"

namespace swbench {

namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// Throws when a VolPack call failed, naming the call and VolPack's message.
void check(vpResult rc, const char* call) {
  if (rc == VP_OK) return;
  const char* msg = vpGetErrorString(rc);
  throw std::runtime_error(std::string("VolPack ") + call + ": " + (msg ? msg : "unknown error") + " (code " +
                           std::to_string(rc) + ")");
}

// 4x4 helpers over VolPack's row-major vpMatrix4 (double[4][4]).
struct M4 {
  double m[4][4] = {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}};
};
M4 mul(const M4& a, const M4& b) {
  M4 r;
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) {
      double s = 0;  // row i of a dot column j of b
      for (int k = 0; k < 4; ++k) s += a.m[i][k] * b.m[k][j];
      r.m[i][j] = s;
    }
  return r;
}
void load(vpContext* vpc, int which, const M4& a) {
  vpMatrix4 m;
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) m[i][j] = a.m[i][j];
  check(vpCurrentMatrix(vpc, which), "vpCurrentMatrix");
  check(vpSetMatrix(vpc, m), "vpSetMatrix");
}

// Scalar (normalized to [0, 1] of value_range) of 8-bit index idx, in the TF's domain.
double tf_value(const sw::TransferFunction& tf, const sw::Volume& v, int idx) {
  double t = idx / 255.0;  // normalized value of this index
  if (tf.domain == sw::TfDomain::normalized) return t;
  return v.value_range[0] + t * (v.value_range[1] - v.value_range[0]);
}

// VolPack's 13-bit normal index of our surface normal at every voxel: the
// gradient by central differences (one-sided at the borders) in physical
// units, as render/classification.cpp computes it, pointing down the gradient;
// 0 (VolPack's zero vector) for a zero gradient.
std::vector<uint16_t> normal_indices(const sw::Volume& v) {
  const int nx = v.dims[0], ny = v.dims[1], nz = v.dims[2];
  auto diff = [](const float* p, int pos, int n, size_t stride, double h) -> double {
    if (n == 1) return 0.0;
    if (pos == 0) return (p[stride] - p[0]) / h;
    if (pos == n - 1) return (p[0] - p[-static_cast<ptrdiff_t>(stride)]) / h;
    return (p[stride] - p[-static_cast<ptrdiff_t>(stride)]) / (2 * h);
  };
  const size_t sy = nx, sz = size_t(nx) * ny;  // strides in voxels
  std::vector<uint16_t> out(v.voxel_count());
  for (int z = 0; z < nz; ++z)
    for (int y = 0; y < ny; ++y)
      for (int x = 0; x < nx; ++x) {
        size_t n = v.index(x, y, z);
        const float* p = &v.data[n];
        double gx = diff(p, x, nx, 1, v.spacing.x), gy = diff(p, y, ny, sy, v.spacing.y),
               gz = diff(p, z, nz, sz, v.spacing.z);  // physical gradient
        double l1 = std::fabs(gx) + std::fabs(gy) + std::fabs(gz);
        out[n] = (l1 > 0 && std::isfinite(l1)) ? static_cast<uint16_t>(vpNormalIndex(-gx, -gy, -gz)) : 0;
      }
  return out;
}

}  // namespace

std::vector<uint8_t> quantize_to_u8(const sw::Volume& v) {
  std::vector<uint8_t> out(v.data.size());
  const double lo = v.value_range[0], span = v.value_range[1] - v.value_range[0];
  if (!(span > 0)) return out;  // constant volume: every voxel is index 0
  const double k = 255.0 / span;  // indices per value
  for (size_t n = 0; n < v.data.size(); ++n) {
    long idx = std::lround((v.data[n] - lo) * k);
    out[n] = static_cast<uint8_t>(std::clamp(idx, 0L, 255L));
  }
  return out;
}

// VolpackRenderer Public Methods

VolpackRenderer::VolpackRenderer(const sw::Volume& volume, const sw::TransferFunction& tf, double min_voxel_opacity)
    : dims_(volume.dims), spacing_(volume.spacing) {
  for (int a = 0; a < 3; ++a)
    if (dims_[a] < 2 || dims_[a] > VP_MAX_VOLUME_DIM)
      throw std::invalid_argument("VolPack needs 2.." + std::to_string(VP_MAX_VOLUME_DIM) + " voxels per axis (got " +
                                  std::to_string(dims_[a]) + ")");
  try {
    classify(volume, tf, min_voxel_opacity);
  } catch (...) {  // no destructor runs for a throwing constructor
    for (vpContext*& c : contexts_)
      if (c) vpDestroyContext(c), c = nullptr;
    throw;
  }
}

void VolpackRenderer::classify(const sw::Volume& volume, const sw::TransferFunction& tf, double min_voxel_opacity) {
  setup_.shaded = tf.shading.enabled;
  setup_.color_channels = tf.is_grey() ? 1 : 3;
  const int ch = setup_.color_channels;
  setup_.materials = setup_.shaded ? ch + 1 : 1;  // one per colour channel + specular, or just the TF colour
  const int nm = setup_.materials;
  const double s_min = std::min({spacing_.x, spacing_.y, spacing_.z});  // our reference length
  setup_.per_axis_contexts = !(spacing_.x == spacing_.y && spacing_.y == spacing_.z);

  // Raw voxels. Unshaded: {uint16 scalar index} (the colour field must be 2
  // bytes). Shaded: {uint16 normal index, uint8 scalar}. The shade fields come
  // first and are all VolPack keeps in its classified copies.
  auto t0 = std::chrono::steady_clock::now();
  std::vector<uint8_t> scalars = quantize_to_u8(volume);
  const size_t count = volume.voxel_count();
  const int voxel_bytes = setup_.shaded ? 3 : 2;
  std::vector<uint8_t> raw(count * voxel_bytes);
  if (setup_.shaded) {
    std::vector<uint16_t> normals = normal_indices(volume);
    for (size_t n = 0; n < count; ++n) {
      uint8_t* p = &raw[n * 3];
      p[0] = static_cast<uint8_t>(normals[n] & 0xff);  // little-endian short at offset 0
      p[1] = static_cast<uint8_t>(normals[n] >> 8);
      p[2] = scalars[n];
    }
  } else {
    for (size_t n = 0; n < count; ++n) raw[n * 2] = scalars[n];
  }
  setup_.quantize_ms = ms_since(t0);

  // Opacity per 8-bit scalar, per reference length.
  std::array<float, 256> alpha{};  // uncorrected
  for (int i = 0; i < 256; ++i) alpha[i] = static_cast<float>(std::clamp(tf.opacity_at(tf_value(tf, volume, i)), 0.0, 1.0));
  // VolPack 1.0 crashes or loops forever rendering a classified volume
  // without a single voxel, so refuse one up front.
  std::array<bool, 256> present{};  // scalar index occurs in the volume
  for (uint8_t q : scalars) present[q] = true;
  bool any = false;  // some voxel survives classification
  for (int i = 0; i < 256; ++i) any = any || (present[i] && alpha[i] > min_voxel_opacity);
  if (!any)
    throw EmptyClassification("every voxel has opacity <= " + std::to_string(min_voxel_opacity) +
                              " (the min voxel opacity): nothing to render");

  // Shared shading tables.
  if (!setup_.shaded) {
    // colour = TF colour of the scalar, 0..255
    color_table_.assign(256 * ch, 0.0f);
    for (int i = 0; i < 256; ++i) {
      sw::Vec3 c = tf.color_at(tf_value(tf, volume, i));
      for (int k = 0; k < ch; ++k) color_table_[i * ch + k] = static_cast<float>(255.0 * std::clamp(c[k], 0.0, 1.0));
    }
  } else {
    // Weights: material c (< ch) carries channel c of the TF colour, the last
    // one (specular) weight 1: colour = sum_m w_m(s) * shade[normal][m].
    weight_table_.assign(256 * nm, 0.0f);
    for (int i = 0; i < 256; ++i) {
      sw::Vec3 c = tf.color_at(tf_value(tf, volume, i));
      for (int k = 0; k < ch; ++k) weight_table_[i * nm + k] = static_cast<float>(std::clamp(c[k], 0.0, 1.0));
      weight_table_[i * nm + ch] = 1.0f;
    }
    color_table_.assign(size_t(VP_NORM_MAX + 1) * nm * ch, 0.0f);  // filled by vpShadeTable per view
  }

  const int contexts = setup_.per_axis_contexts ? 3 : 1;
  const int enable_codes[3] = {VP_VIEW_X_AXIS, VP_VIEW_Y_AXIS, VP_VIEW_Z_AXIS};
  const int size_codes[3] = {VP_VIEW_X_SIZE, VP_VIEW_Y_SIZE, VP_VIEW_Z_SIZE};
  const int maxdim = std::max({dims_[0], dims_[1], dims_[2]});
  for (int c = 0; c < contexts; ++c) {
    vpContext* vpc = contexts_[c] = vpCreateContext();
    if (!vpc) throw std::runtime_error("vpCreateContext failed");
    check(vpSetVolumeSize(vpc, dims_[0], dims_[1], dims_[2]), "vpSetVolumeSize");
    int scalar_field;  // field VolPack classifies on
    if (setup_.shaded) {
      check(vpSetVoxelSize(vpc, voxel_bytes, 2, 2, 1), "vpSetVoxelSize");
      check(vpSetVoxelField(vpc, 0, 2, 0, VP_NORM_MAX), "vpSetVoxelField(normal)");
      check(vpSetVoxelField(vpc, 1, 1, 2, 255), "vpSetVoxelField(scalar)");
      scalar_field = 1;
    } else {
      check(vpSetVoxelSize(vpc, voxel_bytes, 1, 1, 1), "vpSetVoxelSize");
      check(vpSetVoxelField(vpc, 0, 2, 0, 255), "vpSetVoxelField(scalar)");
      scalar_field = 0;
    }
    check(vpSetRawVoxels(vpc, raw.data(), static_cast<int>(raw.size()), voxel_bytes, voxel_bytes * dims_[0],
                         voxel_bytes * dims_[0] * dims_[1]),
          "vpSetRawVoxels");

    // Per-axis contexts: opacity (and the threshold) per slice step along k,
    //     a_k = 1 - (1 - a)^(s_k / s_min).
    const double d = setup_.per_axis_contexts ? spacing_[c] / s_min : 1.0;  // slice step in reference lengths
    std::vector<float>& table = classify_tables_[c];
    table.resize(256);
    for (int i = 0; i < 256; ++i) table[i] = sw::corrected_alpha(alpha[i], d);
    check(vpSetClassifierTable(vpc, 0, scalar_field, table.data(), static_cast<int>(table.size() * sizeof(float))),
          "vpSetClassifierTable");
    check(vpSetd(vpc, VP_MIN_VOXEL_OPACITY, sw::corrected_alpha(min_voxel_opacity, d)),
          "vpSetd(VP_MIN_VOXEL_OPACITY)");
    set_up_shader(vpc, tf);
    // Intermediate image hints: at most (i + |shear| k) + 2 per side, |shear| <= 1.
    check(vpSeti(vpc, VP_INT_WIDTH_HINT, 2 * maxdim + 2), "vpSeti(VP_INT_WIDTH_HINT)");
    check(vpSeti(vpc, VP_INT_HEIGHT_HINT, 2 * maxdim + 2), "vpSeti(VP_INT_HEIGHT_HINT)");
    if (setup_.per_axis_contexts)
      for (int a = 0; a < 3; ++a) check(vpEnable(vpc, enable_codes[a], a == c ? 1 : 0), "vpEnable(VP_VIEW_*_AXIS)");

    // Classification: run-length encoded copies (three, or axis c's).
    t0 = std::chrono::steady_clock::now();
    check(vpClassifyVolume(vpc), "vpClassifyVolume");
    setup_.classify_ms += ms_since(t0);
    for (int a = 0; a < 3; ++a) {
      if (setup_.per_axis_contexts && a != c) continue;
      int bytes = 0;  // size of this axis' classified copy
      check(vpGeti(vpc, size_codes[a], &bytes), "vpGeti(VP_VIEW_*_SIZE)");
      setup_.rle_bytes[a] = bytes;
    }
    // The raw voxels are not needed by vpRenderClassifiedVolume; `raw` is
    // freed on return, so VolPack must not keep the pointer.
    vpSetRawVoxels(vpc, nullptr, 0, voxel_bytes, voxel_bytes * dims_[0], voxel_bytes * dims_[0] * dims_[1]);
  }
  active_ = contexts_[0];
}

void VolpackRenderer::set_up_shader(vpContext* vpc, const sw::TransferFunction& tf) {
  const int ch = setup_.color_channels, nm = setup_.materials;
  if (!setup_.shaded) {
    check(vpSetLookupShader(vpc, ch, 1, 0, color_table_.data(), static_cast<int>(color_table_.size() * sizeof(float)),
                            0, nullptr, 0),
          "vpSetLookupShader");
    return;
  }
  check(vpSetLookupShader(vpc, ch, nm, 0, color_table_.data(), static_cast<int>(color_table_.size() * sizeof(float)),
                          1, weight_table_.data(), static_cast<int>(weight_table_.size() * sizeof(float))),
        "vpSetLookupShader");
  // Light colours carry I_l / I_max; I_max moves into the diffuse and
  // specular coefficients (VolPack wants light colours in [0, 1]).
  const sw::Shading& s = tf.shading;
  if (s.lights.size() > VP_MAX_LIGHTS)
    throw std::invalid_argument("VolPack supports at most " + std::to_string(VP_MAX_LIGHTS) + " lights");
  double imax = 0;  // largest light intensity
  for (const sw::Light& l : s.lights) imax = std::max(imax, l.intensity);
  if (!(imax > 0)) imax = 1;
  const double ka = s.ambient, kd = s.diffuse * imax, ks = s.specular * imax;
  for (int m = 0; m < nm; ++m) {
    double amb[3] = {0, 0, 0}, dif[3] = {0, 0, 0}, spe[3] = {0, 0, 0};  // material coefficients per channel
    if (m < ch) {
      for (int k = 0; k < 3; ++k)
        if (ch == 1 || k == m) amb[k] = ka, dif[k] = kd;
    } else {
      spe[0] = spe[1] = spe[2] = ks;
    }
    const int mat = VP_MATERIAL0 + m;
    check(vpSetMaterial(vpc, mat, VP_AMBIENT, VP_BOTH_SIDES, amb[0], amb[1], amb[2]), "vpSetMaterial(ambient)");
    check(vpSetMaterial(vpc, mat, VP_DIFFUSE, VP_BOTH_SIDES, dif[0], dif[1], dif[2]), "vpSetMaterial(diffuse)");
    check(vpSetMaterial(vpc, mat, VP_SPECULAR, VP_BOTH_SIDES, spe[0], spe[1], spe[2]), "vpSetMaterial(specular)");
    check(vpSetMaterial(vpc, mat, VP_SHINYNESS, VP_BOTH_SIDES, s.shininess, 0, 0), "vpSetMaterial(shininess)");
  }
  // Light vectors are taken through the model matrix when set: set them in
  // world space (= our eye space, the camera never moves) with it at identity.
  // VolPack's vector points towards the light (N.L and H = L + V in vp_shade.c).
  load(vpc, VP_MODEL, M4{});
  for (int l = 0; l < VP_MAX_LIGHTS; ++l) {
    bool on = l < static_cast<int>(s.lights.size());
    check(vpEnable(vpc, VP_LIGHT0 + l, on ? 1 : 0), "vpEnable(light)");
    if (!on) continue;
    const sw::Light& li = s.lights[l];
    double c = li.intensity / imax;  // light colour
    check(vpSetLight(vpc, VP_LIGHT0 + l, VP_DIRECTION, li.direction.x, li.direction.y, li.direction.z),
          "vpSetLight(direction)");
    check(vpSetLight(vpc, VP_LIGHT0 + l, VP_COLOR, c, c, c), "vpSetLight(colour)");
  }
  check(vpEnable(vpc, VP_LIGHT_BOTH_SIDES, 1), "vpEnable(VP_LIGHT_BOTH_SIDES)");  // |N.L|, |N.H| as ours
}

VolpackRenderer::~VolpackRenderer() {
  for (vpContext* c : contexts_)
    if (c) vpDestroyContext(c);
}

// VolPack's image_from_object is
//     vm = viewport * project * view * model * pre,                 (vp_view.c VPComputeViewTransform)
//     pre: voxel -> (voxel - len/2) / maxdim,  viewport: x,y -> (x+1) W/2, (y+1) H/2, z -> (1 - z)/2,
// and an output pixel (x, y) samples vm's image point (x, y) (vp_warpA.m4),
// memory row y being image y. Ours puts pixel (c, r) at (c + 0.5, r + 0.5) of
// image_from_voxel, row 0 at the top, larger depth nearer; VolPack composites
// from larger image z too (reverse_slice_order in vp_view.c). So we want
//     vm = [image_from_voxel shifted by (-0.5, -0.5, 0)]
// and then VolPack's memory rows are our rows (no flip). Shading uses only
// the model matrix (lights and the eye direction +z go to object space through
// its inverse, vp_shade.c), so model = R, the pure rotation world_from_volume,
// and the rest goes into the view matrix:
//     view = viewport^-1 * vm * pre^-1 * R^T,  project = identity.
// With R pure, N.(R^T L) = (R N).L for our physical normals N: exact lighting
// also for anisotropic spacing.
//
// Depth is scaled to pixels like x and y, so that VolPack's choice of the
// principal axis (the object axis whose image is most nearly along image z,
// FactorAffineView) compares angles; with per-axis contexts our axis is
// imposed instead (VP_AXIS_OVERRIDE).
void VolpackRenderer::set_view(const sw::View& view, double max_ray_opacity) {
  const sw::Affine3 ifv = sw::image_from_voxel(view, dims_, spacing_);  // (c, r, depth) from voxel
  if (setup_.per_axis_contexts) {
    const int axis = sw::factorize(ifv, dims_, spacing_).axis_k;  // our principal axis
    active_ = contexts_[axis];
    check(vpSeti(active_, VP_AXIS_OVERRIDE, axis), "vpSeti(VP_AXIS_OVERRIDE)");
  }
  vpContext* vpc = active_;
  double px_per_unit = 0;  // image scale: row 0 of linear * S^-1 has this length
  for (int j = 0; j < 3; ++j) px_per_unit += std::pow(ifv.linear.m[0][j] / spacing_[j], 2);
  px_per_unit = std::sqrt(px_per_unit);
  M4 vm;
  for (int i = 0; i < 3; ++i) {
    const double k = i < 2 ? 1.0 : px_per_unit;  // depth in pixels
    for (int j = 0; j < 3; ++j) vm.m[i][j] = k * ifv.linear.m[i][j];
    vm.m[i][3] = i < 2 ? ifv.offset[i] - 0.5 : k * ifv.offset[i];
  }
  const int maxdim = std::max({dims_[0], dims_[1], dims_[2]});
  M4 pre_inv;  // object -> voxel
  for (int a = 0; a < 3; ++a) {
    pre_inv.m[a][a] = maxdim;
    pre_inv.m[a][3] = dims_[a] * 0.5;
  }
  const double w = view.width, h = view.height;
  M4 viewport_inv;  // VolPack image -> clip
  viewport_inv.m[0][0] = 2.0 / w;
  viewport_inv.m[0][3] = -1.0;
  viewport_inv.m[1][1] = 2.0 / h;
  viewport_inv.m[1][3] = -1.0;
  viewport_inv.m[2][2] = -2.0;
  viewport_inv.m[2][3] = 1.0;
  const sw::Mat3 r = view.world_from_volume_rotation();
  M4 model, model_inv;  // R and R^T
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      model.m[i][j] = r.m[i][j];
      model_inv.m[j][i] = r.m[i][j];
    }
  const M4 view_m = mul(mul(mul(viewport_inv, vm), pre_inv), model_inv);
  load(vpc, VP_PROJECT, M4{});
  load(vpc, VP_VIEW, view_m);
  load(vpc, VP_MODEL, model);

  const int bpp = setup_.color_channels == 1 ? 2 : 4;  // LUMINANCEA or RGBA bytes
  if (view.width != width_ || view.height != height_ || pixels_.empty()) {
    width_ = view.width;
    height_ = view.height;
    pixels_.assign(size_t(width_) * height_ * bpp, 0);
  }
  check(vpSetImage(vpc, pixels_.data(), width_, height_, width_ * bpp,
                   setup_.color_channels == 1 ? VP_LUMINANCEA : VP_RGBA),
        "vpSetImage");
  check(vpSetd(vpc, VP_MAX_RAY_OPACITY, max_ray_opacity), "vpSetd(VP_MAX_RAY_OPACITY)");
}

void VolpackRenderer::shade() {
  if (!setup_.shaded) return;
  check(vpShadeTable(active_), "vpShadeTable");
  // VolPack's zero normal (indices 0 and 1) gets only the ambient term; ours
  // gives a zero gradient the unshaded colour: factor 1, no specular.
  const int ch = setup_.color_channels, nm = setup_.materials;
  for (int idx = 0; idx < 2; ++idx)
    for (int m = 0; m < nm; ++m)
      for (int k = 0; k < ch; ++k)
        color_table_[(size_t(idx) * nm + m) * ch + k] = (m < ch && (ch == 1 || k == m)) ? 255.0f : 0.0f;
}

void VolpackRenderer::render() { check(vpRenderClassifiedVolume(active_), "vpRenderClassifiedVolume"); }

sw::Image VolpackRenderer::render(const sw::View& view, double max_ray_opacity) {
  set_view(view, max_ray_opacity);
  shade();
  render();
  return image();
}

sw::Image VolpackRenderer::image() const {
  sw::Image img(width_, height_);
  const size_t n = size_t(width_) * height_;
  for (size_t p = 0; p < n; ++p) {
    float* out = &img.rgba[p * 4];
    if (setup_.color_channels == 1) {
      float l = pixels_[p * 2] / 255.0f;  // premultiplied luminance
      out[0] = out[1] = out[2] = l;
      out[3] = pixels_[p * 2 + 1] / 255.0f;
    } else {
      for (int k = 0; k < 4; ++k) out[k] = pixels_[p * 4 + k] / 255.0f;
    }
  }
  return img;
}

std::vector<uint8_t> VolpackRenderer::rgb8() const {
  const size_t n = size_t(width_) * height_;
  std::vector<uint8_t> out(n * 3);
  for (size_t p = 0; p < n; ++p)
    for (int k = 0; k < 3; ++k)
      out[p * 3 + k] = setup_.color_channels == 1 ? pixels_[p * 2] : pixels_[p * 4 + k];
  return out;
}

int VolpackRenderer::principal_axis() const {
  int axis = -1;  // VP_X_AXIS, VP_Y_AXIS or VP_Z_AXIS
  vpGeti(active_, VP_VIEW_AXIS, &axis);
  return axis;
}

}  // namespace swbench
