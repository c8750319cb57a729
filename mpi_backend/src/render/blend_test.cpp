// blend_test.cpp: the blend modes against projections computed directly, and their skips against dense encodings.
#include "render/blend.h"

#include <gtest/gtest.h>

#include <cmath>

#include "phantoms.h"
#include "render/slice_compositing.h"
#include "render/renderer.h"
#include "render/rle.h"
#include "render/warp.h"

namespace sw {
namespace {

const BlendMode kProjections[] = {BlendMode::mip, BlendMode::minip, BlendMode::average};

// The registry against the schema's enum: protocol/names_test.cpp.
TEST(Blend, NamesRoundTripAndUnknownNamesListTheModes) {
  ASSERT_EQ(blend_mode_names().size(), 4u);
  for (size_t n = 0; n < blend_mode_names().size(); ++n) {
    const BlendMode m = static_cast<BlendMode>(n);
    EXPECT_EQ(blend_mode_from_name(blend_mode_name(m)), m);
  }
  try {
    blend_mode_from_name("maximum");
    FAIL() << "an unknown mode must throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("one of: composite, mip, minip, average"), std::string::npos) << e.what();
  }
}

// A colour TF with a window: transparent below 60 and above 200 (so mip and minip both skip).
TransferFunction window_tf() {
  TransferFunction tf;
  tf.name = "test-window";
  tf.domain = TfDomain::absolute;
  tf.opacity = {{59.5, 0.0}, {60, 0.3}, {200, 0.9}, {200.5, 0.0}};
  tf.color = {{0, {1, 0.2, 0.1}}, {128, {0.2, 1, 0.3}}, {255, {0.1, 0.3, 1}}};
  return tf;
}

// For minip: only low values visible (transparent above 40), so the bright air is skipped.
TransferFunction low_tf() {
  TransferFunction tf = window_tf();
  tf.opacity = {{0, 0.5}, {160, 0.8}, {160.5, 0.0}};  // the blobs' cores, inverted (255 - at least 95)
  return tf;
}

// What projection m makes of one ray's values value(z), z = 0 .. nz-1: the largest, the smallest or the mean.
template <class Value>
double projected(BlendMode m, int nz, Value value) {
  double mx = -1e30, mn = 1e30, sum = 0;
  for (int z = 0; z < nz; ++z) {
    const double v = value(z);
    mx = std::max(mx, v), mn = std::min(mn, v), sum += v;
  }
  return m == BlendMode::mip ? mx : m == BlendMode::minip ? mn : sum / nz;
}

// Premultiplied RGBA of class coordinate x read from the table as classify_projection does.
std::array<double, 4> classified(const ClassificationTable& t, double x) {
  const int c0 = int(std::floor(x)), c1 = std::min(c0 + 1, int(t.alpha.size()) - 1);
  const double w = x - c0;
  auto a = [&](int c) { return t.alpha[c] > 0 ? double(t.alpha[c]) : 0.0; };
  const double al = a(c0) + w * (a(c1) - a(c0));
  std::array<double, 4> out;
  for (int ch = 0; ch < 3; ++ch) out[ch] = al * (t.rgb[c0][ch] + w * (t.rgb[c1][ch] - t.rgb[c0][ch]));
  out[3] = al;
  return out;
}

// At azimuth 0, elevation 0 and zoom sqrt(2) an n x n image of an n x n x nz volume
// (nz <= n) puts pixel (c, r) on the ray through voxels (c, n - 1 - r, z): each mode
// is then the max, min or mean of the column's values, classified.
TEST(Blend, ProjectionsAlongTheViewingAxisEqualTheColumnsMaxMinAndMean) {
  const int n = 24, nz = 17;
  Volume vol = test::make_blobs(n, n, nz);
  for (size_t q = 0; q < vol.data.size(); ++q) vol.data[q] = std::min(255.0f, vol.data[q] + 30.0f);  // air at 30
  test::fill_box(vol, 3, 9, 14, 20, 0, nz, 150);  // a rod through every slice: what minip shows
  auto shared = std::make_shared<Volume>(vol);
  Renderer r(shared);
  const TransferFunction tf = window_tf();
  r.set_transfer_function(tf);
  const ClassQuantizer quant = make_quantizer(vol);
  const ClassificationTable table = build_classification_table(tf, vol, quant, false);
  View view;
  view.zoom = std::sqrt(2.0);
  view.width = view.height = n;
  for (BlendMode m : kProjections) {
    SCOPED_TRACE(blend_mode_name(m));
    RenderOptions o;
    o.blend = m;
    const Image img = r.render(view, o);
    double worst = 0;
    int visible = 0;
    for (int row = 0; row < n; ++row)
      for (int c = 0; c < n; ++c) {
        const double x = projected(m, nz, [&](int z) { return double(quant.index_of(vol.at(c, n - 1 - row, z))); });
        const std::array<double, 4> want = classified(table, x);
        visible += want[3] > 0;
        for (int ch = 0; ch < 4; ++ch) worst = std::max(worst, std::fabs(img.pixel(c, row)[ch] - want[ch]));
      }
    EXPECT_LE(worst, 1e-4);
    EXPECT_GE(visible, 36) << "the phantom (minip: the rod) must show in every mode";
  }
  // The modes differ from each other and from composite.
  RenderOptions mip, minip;
  mip.blend = BlendMode::mip;
  minip.blend = BlendMode::minip;
  EXPECT_NE(r.render(view, mip).rgba, r.render(view, minip).rgba);
  EXPECT_NE(r.render(view, mip).rgba, r.render(view, RenderOptions{}).rgba);
}

// Projections of data whose classes are placed for the TF (float data, integer data of more than
// 4096 values) and of a TF with gradient opacity (classes = value classes x gradient bins): at
// azimuth 0, elevation 0 each mode is the max, min or mean of the column's (class) values with the
// TF evaluated there; projections ignore gradient opacity, bit for bit.
TEST(Blend, ProjectionsOfPlacedClassesAndGradientBinsFollowTheValues) {
  const int n = 24, nz = 17;
  Volume base = test::make_blobs(n, n, nz);
  for (float& v : base.data) v = std::min(255.0f, v + 30.0f);
  test::fill_box(base, 3, 9, 14, 20, 0, nz, 150);
  struct Data {
    const char* name;
    float scale, offset;
    ScalarType dtype;
  };
  for (const Data& d : {Data{"f32", 0.013f, -0.7f, ScalarType::f32}, Data{"u16 wide", 257, 0, ScalarType::u16}}) {
    Volume vol = base;
    vol.dtype = d.dtype;
    for (float& v : vol.data) v = v * d.scale + d.offset;
    update_value_range(vol);
    TransferFunction tf = window_tf();
    tf.domain = TfDomain::normalized;  // breakpoints where window_tf has them, on this data's range
    const double lo = vol.value_range[0], span = vol.value_range[1] - lo;
    for (auto& p : tf.opacity) p.value = std::clamp((p.value * d.scale + d.offset - lo) / span, 0.0, 1.0);
    for (auto& p : tf.color) p.value = std::clamp((p.value * d.scale + d.offset - lo) / span, 0.0, 1.0);
    TransferFunction low = tf;
    low.opacity = {{0, 0.5}, {0.2, 0.8}, {0.21, 0.0}};
    Renderer r(std::make_shared<Volume>(vol));
    View view;
    view.zoom = std::sqrt(2.0);
    view.width = view.height = n;
    for (BlendMode m : kProjections) {
      SCOPED_TRACE(std::string(d.name) + " " + blend_mode_name(m));
      const TransferFunction& used = m == BlendMode::minip ? low : tf;
      const ClassQuantizer q = make_quantizer(vol, used, 0);
      ASSERT_FALSE(q.values.empty()) << "the classes must be placed for the TF";
      r.set_transfer_function(used);
      RenderOptions o;
      o.blend = m;
      const Image img = r.render(view, o);
      double worst = 0;
      int visible = 0;
      for (int row = 0; row < n; ++row)
        for (int c = 0; c < n; ++c) {
          const double v =  // of the values the voxels' classes stand for
              projected(m, nz, [&](int z) { return double(q.value_of(q.index_of(vol.at(c, n - 1 - row, z)))); });
          const double x = (v - lo) / span, a = used.opacity_at(x);
          const Vec3 col = used.color_at(x);
          const double want[4] = {a * col.x, a * col.y, a * col.z, a};
          visible += a > 0.05;
          for (int ch = 0; ch < 4; ++ch) worst = std::max(worst, std::fabs(img.pixel(c, row)[ch] - want[ch]));
        }
      EXPECT_LE(worst, 2e-3);
      EXPECT_GE(visible, 36);
      // Gradient opacity (classes with gradient bins) changes no projection.
      TransferFunction graded = used;
      for (const std::vector<GradientOpacityPoint>& g :
           {std::vector<GradientOpacityPoint>{{0, 1}, {1, 1}}, std::vector<GradientOpacityPoint>{{0, 0}, {0.3, 0}, {0.6, 1}, {1, 1}}}) {
        graded.gradient_opacity = g;
        r.set_transfer_function(graded);
        EXPECT_EQ(r.render(view, o).rgba, img.rgba) << "gradient opacity with " << g.size() << " points";
      }
    }
  }
}

// What mip and minip skip (voxels outside every visible footprint) and their
// saturation skip change nothing: the image equals, bit for bit, the one from an
// encoding that keeps every voxel, at oblique views on all three axes.
TEST(Blend, SkippedVoxelsChangeNothingBitForBit) {
  for (BlendMode m : {BlendMode::mip, BlendMode::minip}) {
    Volume vol = test::make_blobs(23, 19, 17, {1, 1.5, 0.8});
    if (m == BlendMode::minip)  // dark blobs in bright air: minip skips the air
      for (float& v : vol.data) v = 255 - v;
    Renderer r(std::make_shared<Volume>(vol));
    const ClassQuantizer quant = make_quantizer(vol);
    const std::vector<uint16_t> cls = quantize_volume(vol, quant);
    const TransferFunction tf = m == BlendMode::mip ? window_tf() : low_tf();
    r.set_transfer_function(tf);
    const ClassificationTable table = build_classification_table(tf, vol, quant, false);
    const int count = int(table.alpha.size());
    for (auto [az, el] : {std::pair{20.0, 10.0}, {70.0, 15.0}, {135.0, 60.0}, {250.0, -30.0}}) {
      SCOPED_TRACE(std::string(blend_mode_name(m)) + " az=" + std::to_string(az) + " el=" + std::to_string(el));
      View view;
      view.azimuth = az;
      view.elevation = el;
      view.width = 40;
      view.height = 36;
      RenderOptions o;
      o.blend = m;
      const Image got = r.render(view, o);
      // Dense: every voxel encoded, no saturation skip.
      const ViewFactorization f = factorize(image_from_voxel(view, vol.dims, vol.spacing), vol.dims, vol.spacing);
      const std::vector<float> all(count, 1.0f);
      EncodeInput in;
      in.classes = cls.data();
      in.dims = vol.dims;
      in.alpha = &all;
      in.axis_k = f.axis_k;
      const RleVolume<VoxelUnshaded> rle = encode_rle<VoxelUnshaded>(in);
      const RleVolume<VoxelUnshaded> skipping = [&] {
        const VoxelVisibility vis = blend_visibility(m, table.alpha, 0);
        EncodeInput s = in;
        s.alpha = &vis.alpha;
        s.keep_footprint = vis.keep_footprint;
        return encode_rle<VoxelUnshaded>(s);
      }();
      EXPECT_LT(skipping.voxels.size(), rle.voxels.size() / 2) << "the TF must let the mode skip voxels";
      FrameTables ft;
      build_projection_tables(m, table, &ft);
      IntermediateImage inter, colours;
      inter.reset(0, 0, f.inter_width, f.inter_height, 2);
      composite_slices(rle, f, ft, INFINITY, 0, f.nk, inter, nullptr, m);
      classify_projection(Projection{m, &table, 0}, inter, &colours);
      Image want(view.width, view.height);
      warp_intermediate(colours, f, WarpOwnership{}, want);
      EXPECT_EQ(got.rgba, want.rgba);
      int visible = 0;  // an empty image would equal any other empty one
      for (size_t q = 3; q < got.rgba.size(); q += 4) visible += got.rgba[q] > 0.05f;
      EXPECT_GE(visible, 30) << "the mode must show the blobs (measured 62-159 pixels)";
    }
  }
}

// The encodings: average keeps every voxel, mip and minip their footprints, composite its classes.
TEST(Blend, VisibilityPerMode) {
  const std::vector<float> alpha = {0, 0, 0.5f, 0, 0.7f, 0, 0};
  const VoxelVisibility c = blend_visibility(BlendMode::composite, alpha, 0);
  EXPECT_EQ(c.alpha, alpha);
  EXPECT_FALSE(c.keep_footprint);
  EXPECT_EQ(blend_visibility(BlendMode::average, alpha, 0).alpha, std::vector<float>(7, 1.0f));
  EXPECT_EQ(blend_visibility(BlendMode::mip, alpha, 0).alpha, (std::vector<float>{0, 0, 1, 1, 1, 1, 1}));
  EXPECT_EQ(blend_visibility(BlendMode::minip, alpha, 0).alpha, (std::vector<float>{1, 1, 1, 1, 1, 0, 0}));
  EXPECT_EQ(blend_visibility(BlendMode::mip, alpha, 0.6f).alpha, (std::vector<float>{0, 0, 0, 0, 1, 1, 1}));
  EXPECT_TRUE(blend_visibility(BlendMode::mip, alpha, 0).keep_footprint);
}

}  // namespace
}  // namespace sw
