// volpack_phantom.cpp: the orientation phantom, its transfer function and the marker check.
#include "volpack_phantom.h"

#include <array>
#include <cmath>
#include <cstdio>

namespace swbench {

namespace {

constexpr int kN = 64;                  // phantom voxels per axis
constexpr double kCentre = (kN - 1) / 2.0;  // 31.5, the centre of voxel indices
constexpr double kOffset = 20;          // marker centres are this far out along their axis

// A cube of `size` voxels centred (like the volume) at centre + offset.
struct Block {
  const char* name;     // marker name
  float value;          // voxel value (u8 scale)
  int size;             // edge in voxels (even, so the centre lies on a voxel corner)
  sw::Vec3 offset;      // centre relative to the volume centre, voxels
};
const Block kCore{"core", 64, 12, {0, 0, 0}};
const Block kMarkers[3] = {{"+x", 128, 8, {kOffset, 0, 0}},
                           {"+y", 192, 6, {0, kOffset, 0}},
                           {"+z", 255, 4, {0, 0, kOffset}}};

void fill(sw::Volume& v, const Block& b) {
  int lo[3];  // first voxel of the block along each axis
  for (int a = 0; a < 3; ++a) lo[a] = static_cast<int>(std::lround(kCentre + b.offset[a] - (b.size - 1) / 2.0));
  for (int z = lo[2]; z < lo[2] + b.size; ++z)
    for (int y = lo[1]; y < lo[1] + b.size; ++y)
      for (int x = lo[0]; x < lo[0] + b.size; ++x) v.data[v.index(x, y, z)] = b.value;
}

// Dominant channel of a premultiplied pixel at least `floor` bright: 0 red,
// 1 green, 2 blue, -1 none.
int marker_colour(const uint8_t* p, int floor) {
  for (int c = 0; c < 3; ++c) {
    int o1 = p[(c + 1) % 3], o2 = p[(c + 2) % 3];
    if (p[c] >= floor && 2 * o1 < p[c] && 2 * o2 < p[c]) return c;
  }
  return -1;
}

}  // namespace

sw::Volume make_phantom(sw::Vec3 spacing) {
  sw::Volume v;
  v.dims = {kN, kN, kN};
  v.spacing = spacing;
  v.dtype = sw::ScalarType::u8;
  v.name = "phantom";
  v.data.assign(v.voxel_count(), 0.0f);
  fill(v, kCore);
  for (const Block& b : kMarkers) fill(v, b);
  v.value_range = {0, 255};  // 0 and 255 are both present
  return v;
}

sw::TransferFunction phantom_transfer_function() {
  sw::TransferFunction tf;
  tf.name = "phantom";
  tf.domain = sw::TfDomain::normalized;
  tf.opacity = {{0.0, 0.0}, {0.2, 0.0}, {0.2, 1.0}, {1.0, 1.0}};  // a step: background clear, blocks opaque
  const sw::Vec3 grey{0.6, 0.6, 0.6}, red{1, 0, 0}, green{0, 1, 0}, blue{0, 0, 1};
  tf.color = {{0.0, grey},    {0.375, grey},  {0.375, red},   {0.625, red},
              {0.625, green}, {0.875, green}, {0.875, blue},  {1.0, blue}};  // core 0.25, markers 0.5/0.75/1
  tf.shading.enabled = false;
  return tf;
}

std::vector<sw::View> phantom_views(int size) {
  std::vector<sw::View> views;
  // (azimuth, elevation): the four sides, the top, and one oblique orbit view
  const double angles[6][2] = {{0, 0}, {90, 0}, {180, 0}, {270, 0}, {0, 90}, {30, 20}};
  for (const auto& a : angles) {
    sw::View v;
    v.azimuth = a[0];
    v.elevation = a[1];
    v.width = v.height = size;
    views.push_back(v);
  }
  return views;
}

ViewCheck check_phantom_image(const sw::View& view, sw::Vec3 spacing, const std::vector<uint8_t>& rgb8,
                              double tolerance_px) {
  ViewCheck out;
  out.azimuth = view.azimuth;
  out.elevation = view.elevation;
  const std::array<int, 3> dims{kN, kN, kN};
  const sw::Affine3 ifv = sw::image_from_voxel(view, dims, spacing);
  const sw::Vec3 centre{kCentre, kCentre, kCentre};
  const sw::Vec3 core = ifv.apply(centre);  // core centre in image space

  // Per marker colour: pixels at least half bright (visibility), and the
  // centroid weighted by brightness over all its pixels, edges included, so
  // that it is sub-pixel exact for a symmetric footprint.
  double sum_w[3] = {0, 0, 0}, sum_c[3] = {0, 0, 0}, sum_r[3] = {0, 0, 0};
  int count[3] = {0, 0, 0};
  for (int r = 0; r < view.height; ++r)
    for (int c = 0; c < view.width; ++c) {
      const uint8_t* px = &rgb8[(size_t(r) * view.width + c) * 3];
      int m = marker_colour(px, 8);
      if (m < 0) continue;
      double w = px[m];  // brightness of the marker's channel
      sum_w[m] += w;
      sum_c[m] += w * (c + 0.5);
      sum_r[m] += w * (r + 0.5);
      if (px[m] >= 128) ++count[m];
    }

  out.pass = true;
  for (int m = 0; m < 3; ++m) {
    const Block& b = kMarkers[m];
    MarkerCheck mc;
    mc.name = b.name;
    sw::Vec3 p = ifv.apply(centre + b.offset);  // predicted (c, r, depth)
    mc.want_c = p.x;
    mc.want_r = p.y;
    // Hidden when farther than the core and straight behind it (the markers
    // are smaller than the core along every axis).
    double dist = std::hypot(p.x - core.x, p.y - core.y);
    mc.expect_visible = !(p.z < core.z && dist < 0.5);
    mc.pixels = count[m];
    if (sum_w[m] > 0) {
      mc.got_c = sum_c[m] / sum_w[m];
      mc.got_r = sum_r[m] / sum_w[m];
    }
    if (mc.expect_visible)
      mc.ok = count[m] >= 4 && std::hypot(mc.got_c - mc.want_c, mc.got_r - mc.want_r) <= tolerance_px;
    else
      mc.ok = count[m] <= 2;  // a stray edge pixel at most
    out.pass = out.pass && mc.ok;
    out.markers.push_back(mc);
  }
  return out;
}

std::string ViewCheck::summary() const {
  char buf[256];
  std::snprintf(buf, sizeof buf, "az=%g el=%g: %s", azimuth, elevation, pass ? "PASS" : "FAIL");
  std::string s = buf;
  for (const MarkerCheck& m : markers) {
    if (m.expect_visible)
      std::snprintf(buf, sizeof buf, "  %s want (%.2f,%.2f) got (%.2f,%.2f) n=%d%s", m.name.c_str(), m.want_c,
                    m.want_r, m.got_c, m.got_r, m.pixels, m.ok ? "" : " <-");
    else
      std::snprintf(buf, sizeof buf, "  %s hidden n=%d%s", m.name.c_str(), m.pixels, m.ok ? "" : " <-");
    s += buf;
  }
  return s;
}

}  // namespace swbench
