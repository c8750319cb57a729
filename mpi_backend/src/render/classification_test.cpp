// classification_test.cpp: classes placed for the transfer function (narrow features), gradient
// opacity, through the quantizer and the serial renderer.
#include "render/classification.h"

#include <gtest/gtest.h>

#include <memory>

#include "phantoms.h"
#include "render/blend.h"
#include "render/renderer.h"

namespace sw {
namespace {

// An opacity spike on one value (the issue's example, absolute domain).
TransferFunction spike_tf(double at, double half_width) {
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  tf.opacity = {{at - half_width, 0}, {at, 1}, {at + half_width, 0}};
  tf.color = {{0, {1, 1, 1}}};
  return tf;
}

// Two cubes in an empty volume: one of value `hit` (the spike's), one of a value next to it.
Volume spike_phantom(ScalarType dtype, std::array<double, 2> range, float hit, float miss) {
  Volume v = test::make_volume(24, 20, 12);
  v.dtype = dtype;
  std::fill(v.data.begin(), v.data.end(), float(range[0]));
  v.data[0] = float(range[1]);  // the value range spans the type
  test::fill_box(v, 3, 9, 4, 10, 2, 10, hit);
  test::fill_box(v, 14, 20, 4, 10, 2, 10, miss);
  update_value_range(v);
  return v;
}

// Alpha of the image's pixels over [u0, u1) x [v0, v1).
double alpha_sum(const Image& im, int u0, int u1, int v0, int v1) {
  double s = 0;
  for (int y = v0; y < v1; ++y)
    for (int x = u0; x < u1; ++x) s += im.pixel(x, y)[3];
  return s;
}

View front_view() {
  View v;  // azimuth 0, elevation 0: looking along z, image columns follow x
  v.width = 48;
  v.height = 40;
  return v;
}

// Pixels strictly inside the image of voxel columns [x0, x1] x rows [y0, y1] (at the centre slice).
struct PixelBox {
  int u0, u1, v0, v1;  // [u0, u1) x [v0, v1)
};
PixelBox inside_of(const Volume& vol, const View& view, double x0, double x1, double y0, double y1) {
  const Affine3 m = image_from_voxel(view, vol.dims, vol.spacing);
  const double z = (vol.dims[2] - 1) * 0.5;
  const Vec3 a = m.apply({x0, y0, z}), b = m.apply({x1, y1, z});
  return {int(std::ceil(std::min(a.x, b.x))) + 1, int(std::floor(std::max(a.x, b.x))),
          int(std::ceil(std::min(a.y, b.y))) + 1, int(std::floor(std::max(a.y, b.y)))};
}
double alpha_sum(const Image& im, const PixelBox& b) { return alpha_sum(im, b.u0, b.u1, b.v0, b.v1); }

TEST(Classification, ExactIntegerClassesDoNotDependOnTheTransferFunction) {
  Volume v = test::make_blobs(10, 9, 8);
  v.value_range = {0, 255};
  const ClassQuantizer plain = make_quantizer(v);
  EXPECT_TRUE(make_quantizer(v, spike_tf(100, 1), 0) == plain);
  EXPECT_TRUE(make_quantizer(v, test::ramp_tf(true, false), 0) == plain);
  EXPECT_EQ(plain.count, 256);
}

TEST(Classification, PlacedClassesHoldTheSpikeOnFullRangeIntegerData) {
  Volume v = spike_phantom(ScalarType::u16, {0, 65535}, 30008, 30007);
  const TransferFunction tf = spike_tf(30008, 1);
  // The 4096 uniform classes put 30007, 30008 and 30009 in one class of alpha 0: the spike is lost.
  const ClassQuantizer uniform = make_quantizer(v);
  const ClassificationTable lost = build_classification_table(tf, v, uniform, false);
  EXPECT_LT(lost.alpha[uniform.index_of(30008.0f)], 0.5f);
  const ClassQuantizer q = make_quantizer(v, tf, 0);
  const ClassificationTable t = build_classification_table(tf, v, q, false);
  EXPECT_LE(q.count, kMaxClasses);
  EXPECT_EQ(q.value_of(q.index_of(30008.0f)), 30008);
  EXPECT_EQ(t.alpha[q.index_of(30008.0f)], 1.0f);
  EXPECT_EQ(t.alpha[q.index_of(30007.0f)], 0.0f);
  EXPECT_EQ(t.alpha[q.index_of(30009.0f)], 0.0f);
  // Every integer voxel value gets the table's exact evaluation where the TF changes.
  for (int value = 29990; value < 30030; ++value)
    EXPECT_EQ(t.alpha[q.index_of(float(value))], float(tf.opacity_at(value))) << value;
}

TEST(Classification, PlacedClassesPutAClassAtEveryBreakpointOfFloatData) {
  Volume v = spike_phantom(ScalarType::f32, {-1.5, 2.25}, 0.3125f, 0.3f);
  const TransferFunction tf = spike_tf(0.3125, 1e-4);
  const ClassQuantizer q = make_quantizer(v, tf, 0);
  const ClassificationTable t = build_classification_table(tf, v, q, false);
  EXPECT_EQ(q.value_of(q.index_of(0.3125f)), 0.3125);
  EXPECT_EQ(t.alpha[q.index_of(0.3125f)], 1.0f);
  EXPECT_EQ(t.alpha[q.index_of(0.3f)], 0.0f);
  // The classes the spike did not need went to its two flanks (where the TF changes).
  int flank = 0;
  for (double value : q.values) flank += std::fabs(value - 0.3125) < 1e-4;
  EXPECT_GT(flank, kMaxClasses - 10);
  // Table error along a flank: classes every 5e-8, slope 1e4: at most ~3e-4.
  for (double x = 0.3124; x < 0.3126; x += 3.7e-7)
    EXPECT_NEAR(t.alpha[q.index_of(float(x))], tf.opacity_at(float(x)), 2e-3) << x;
}

// The spike through the renderer: the voxels carrying the spiked value show, their neighbours' value does not.
void expect_spike_rendered(ScalarType dtype, std::array<double, 2> range, float hit, float miss, double half_width,
                           BlendMode blend = BlendMode::composite) {
  const Volume v = spike_phantom(dtype, range, hit, miss);
  Renderer r(std::make_shared<Volume>(v));
  r.set_transfer_function(spike_tf(hit, half_width));
  const View view = front_view();
  RenderOptions o;
  o.blend = blend;
  const Image im = r.render(view, o);
  const PixelBox shown = inside_of(v, view, 3, 8, 4, 9), hidden = inside_of(v, view, 14, 19, 4, 9);
  ASSERT_GT(shown.u1 - shown.u0, 2);
  ASSERT_GT(shown.v1 - shown.v0, 2);
  const double area = double(shown.u1 - shown.u0) * (shown.v1 - shown.v0);
  EXPECT_GT(alpha_sum(im, shown), 0.9 * area) << "the spike's voxels must show";
  EXPECT_EQ(alpha_sum(im, hidden.u0 - 2, hidden.u1 + 2, 0, view.height), 0.0) << "the neighbouring value must not";
}

TEST(Classification, SpikeOnFullRangeU16DataRendersTheVoxelsThatCarryIt) {
  expect_spike_rendered(ScalarType::u16, {0, 65535}, 30008, 30007, 1);
}

TEST(Classification, SpikeOnFloatDataRendersTheVoxelsThatCarryIt) {
  expect_spike_rendered(ScalarType::f32, {-1.5, 2.25}, 0.3125f, 0.3f, 1e-4);
}

// The issue's spike itself, [[30007, 0], [30008, 1], [30009, 0]], on float data whose values are not
// integers (range -0.75 .. 65535.25): 30008 shows, 30007 does not.
TEST(Classification, TheIssuesSpikeOnFloatDataRendersTheVoxelsThatCarryIt) {
  expect_spike_rendered(ScalarType::f32, {-0.75, 65535.25}, 30008.0f, 30007.0f, 1);
}

// Maximum intensity projection reads the same placed classes: the spike shows there too.
TEST(Classification, TheIssuesSpikeShowsInMaximumIntensityProjection) {
  expect_spike_rendered(ScalarType::u16, {0, 65535}, 30008, 30007, 1, BlendMode::mip);
  expect_spike_rendered(ScalarType::f32, {-0.75, 65535.25}, 30008.0f, 30007.0f, 1, BlendMode::mip);
}

// A ramp along x (gradient 1 per voxel) for x < 16, then a constant (gradient 0).
Volume ramp_then_flat() {
  Volume v = test::make_volume(32, 16, 12);
  for (int z = 0; z < 12; ++z)
    for (int y = 0; y < 16; ++y)
      for (int x = 0; x < 32; ++x) v.data[v.index(x, y, z)] = float(std::min(x, 16) * 8);
  v.value_range = {0, 255};
  return v;
}

TEST(Classification, GradientOpacityOfFactorOneEverywhereChangesNothing) {
  const Volume v = test::make_blobs(26, 22, 18, {1, 1.2, 1.5});
  Renderer plain(std::make_shared<Volume>(v)), graded(std::make_shared<Volume>(v));
  for (const bool shaded : {false, true}) {
    TransferFunction tf = test::ramp_tf(true, shaded);
    plain.set_transfer_function(tf);
    tf.gradient_opacity = {{0, 1}, {0.3, 1}, {1, 1}};
    graded.set_transfer_function(tf);
    for (double az : {0.0, 35.0, 80.0, 150.0}) {
      View view = front_view();
      view.azimuth = az;
      view.elevation = 20;
      const Image a = plain.render(view, RenderOptions{}), b = graded.render(view, RenderOptions{});
      EXPECT_EQ(a.rgba, b.rgba) << "az " << az << (shaded ? " shaded" : "");
    }
  }
}

TEST(Classification, GradientOpacityRemovesHomogeneousRegions) {
  const Volume v = ramp_then_flat();
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  tf.opacity = {{0, 0.2}, {255, 0.2}};
  tf.color = {{0, {1, 0.5, 0.2}}, {255, {0.2, 0.5, 1}}};
  Renderer graded(std::make_shared<Volume>(v)), cropped(std::make_shared<Volume>(v));
  cropped.set_transfer_function(tf);
  // Factor 0 below half the largest gradient, 1 from there: the ramp (normalized gradient 1;
  // x = 16, central difference 4 of 8: 0.5) stays, the flat part (gradient 0) goes.
  tf.gradient_opacity = {{0, 0}, {0.5, 0}, {0.5, 1}, {1, 1}};
  graded.set_transfer_function(tf);
  RenderOptions keep_ramp;
  keep_ramp.crop.max = {17.0 / 32, 1, 1};  // voxels x <= 16
  for (double az : {0.0, 30.0, 100.0}) {
    View view = front_view();
    view.azimuth = az;
    view.elevation = 15;
    const Image g = graded.render(view, RenderOptions{});
    EXPECT_EQ(g.rgba, cropped.render(view, keep_ramp).rgba) << "az " << az;
  }
  // Without the gradient factor the flat part is there.
  const View view = front_view();
  const Image all = cropped.render(view, RenderOptions{});
  const PixelBox flat = inside_of(v, view, 18, 30, 0, 15);
  EXPECT_GT(alpha_sum(all, flat), 1.0);
  EXPECT_EQ(alpha_sum(graded.render(view, RenderOptions{}), flat), 0.0);
}

TEST(Classification, GradientBinsStayWithinTheClassIndex) {
  Volume v = spike_phantom(ScalarType::f32, {-1.5, 2.25}, 0.3125f, 0.3f);
  TransferFunction tf = spike_tf(0.3125, 1e-4);
  tf.gradient_opacity = {{0, 0}, {0.1, 0.2}, {0.1, 0.7}, {0.2, 0.3}, {0.4, 0.9}, {0.6, 0.1}, {0.8, 1}, {1, 0.5}};
  const ClassQuantizer q = make_quantizer(v, tf, 2.0);
  EXPECT_LE(q.gradients.size(), size_t(kMaxGradientBins));
  EXPECT_LT(q.count, 65536);  // the transparent class index (count) fits a uint16
  for (double g : {0.0, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0}) EXPECT_NE(std::find(q.gradients.begin(), q.gradients.end(), g), q.gradients.end()) << g;
  const ClassificationTable t = build_classification_table(tf, v, q, false);
  EXPECT_EQ(t.alpha[q.index_of(0.3125f, 2.0 * 0.4)], float(0.9));
  EXPECT_EQ(t.alpha[q.index_of(0.3125f, 0.0)], 0.0f);
}

}  // namespace
}  // namespace sw
