// renderer_test.cpp: analytic, orientation, early-termination and sweep tests of the serial renderer.
#include "render/renderer.h"

#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <string>

#include "phantoms.h"
#include "io/volume_io.h"
#include "render/classification.h"
#include "render/slice_compositing.h"
#include "render/warp.h"
#include "test_paths.h"

namespace sw {
namespace {

using test::fill_box;
using test::make_volume;
using test::step_tf;

std::shared_ptr<Volume> share(Volume v) { return std::make_shared<Volume>(std::move(v)); }

// Dense reference of composite + warp: visits every voxel and every pixel with
// the same sample formula (no RLE, no skipping), so the RLE walk, the run
// merge and the opaque-pixel links are checked against plain loops.
Image dense_reference(const Volume& vol, const TransferFunction& tf, const View& view) {
  ViewFactorization f = factorize(image_from_voxel(view, vol.dims, vol.spacing), vol.dims, vol.spacing);
  ClassQuantizer q = make_quantizer(vol);
  std::vector<uint16_t> cls = quantize_volume(vol, q);
  ClassificationTable t = build_classification_table(tf, vol, q, false);
  FrameTables ft;
  build_frame_tables(t, f.sample_length, view.world_from_volume_rotation(), &ft);
  const int C = t.grey ? 2 : 4;
  const float* table = C == 2 ? ft.grey.data() : ft.rgba.data();
  IntermediateImage img;
  img.reset(0, 0, f.inter_width, f.inter_height, C);
  auto voxel = [&](int i, int j, int k, float* out) {
    for (int c = 0; c < C; ++c) out[c] = 0;
    if (i < 0 || j < 0 || i >= f.ni || j >= f.nj) return;
    int p[3];
    p[f.axis_i] = i;
    p[f.axis_j] = j;
    p[f.axis_k] = k;
    uint16_t c0 = cls[vol.index(p[0], p[1], p[2])];
    if (t.alpha[c0] <= 0) return;
    for (int c = 0; c < C; ++c) out[c] = table[c0 * C + c];
  };
  for (int n = 0; n < f.nk; ++n) {
    int k = f.slice_at(n);
    double ou = f.offset_u(k), ov = f.offset_v(k);
    int io = int(std::floor(ou)), jo = int(std::floor(ov));
    float fu = float(ou - io), fv = float(ov - jo);
    for (int v = 0; v < f.inter_height; ++v)
      for (int u = 0; u < f.inter_width; ++u) {
        float al[4], ar[4], bl[4], br[4], s[4];
        voxel(u - io - 1, v - jo - 1, k, al);
        voxel(u - io, v - jo - 1, k, ar);
        voxel(u - io - 1, v - jo, k, bl);
        voxel(u - io, v - jo, k, br);
        for (int c = 0; c < C; ++c)
          s[c] = fv * fu * al[c] + fv * (1 - fu) * ar[c] + (1 - fv) * fu * bl[c] + (1 - fv) * (1 - fu) * br[c];
        float* px = img.row(v) + u * C;
        float tr = 1 - px[C - 1];
        for (int c = 0; c < C; ++c) px[c] += tr * s[c];
      }
  }
  Image out(view.width, view.height);
  warp_intermediate(img, f, WarpOwnership{}, out);
  return out;
}

double max_abs_diff(const Image& a, const Image& b) {
  double m = 0;
  for (size_t n = 0; n < a.rgba.size(); ++n) m = std::max(m, double(std::fabs(a.rgba[n] - b.rgba[n])));
  return m;
}

TEST(Renderer, MatchesDenseReferenceGreyAndColour) {
  Volume vol = test::make_blobs(23, 19, 17, {1, 1.5, 0.8});
  for (int variant : {0, 1, 2}) {  // grey ramp, colour ramp, opaque step (exercises opaque-pixel skipping)
    bool colour = variant == 1;
    TransferFunction tf = variant == 2 ? step_tf(60, 1.0) : test::ramp_tf(colour, false);
    Renderer r(share(vol));
    r.set_transfer_function(tf);
    for (double az : {0.0, 17.0, 45.0, 100.0, 200.0, 300.0})
      for (double el : {-60.0, 0.0, 33.0, 90.0}) {
        View v;
        v.azimuth = az;
        v.elevation = el;
        v.roll = az / 3;
        v.width = 48;
        v.height = 40;
        Image got = r.render(v, RenderOptions{});
        Image want = dense_reference(vol, tf, v);
        EXPECT_LT(max_abs_diff(got, want), 2e-6) << "az " << az << " el " << el << " colour " << colour;
      }
  }
}

// A constant slab wider than the view: the centre pixel's alpha is
// 1 - (1 - a)^(path / reference length), path = thickness / cos(theta).
TEST(Renderer, SlabTransmittanceMatchesOpacityCorrection) {
  const double a = 0.07;
  for (Vec3 spacing : {Vec3{1, 1, 1}, Vec3{1, 1, 2}, Vec3{0.5, 0.5, 1.5}}) {
    const int nz = 9;
    Volume vol = make_volume(64, 64, nz, 200, spacing);
    Renderer r(share(vol));
    r.set_transfer_function(step_tf(100, a));
    for (double az : {0.0, 10.0, 15.0}) {  // z stays principal for every spacing below
      View v;
      v.azimuth = az;
      v.width = v.height = 64;
      v.zoom = 3;  // the centre pixel's ray stays inside the slab's interior
      Image img = r.render(v, RenderOptions{});
      double ref = std::min({spacing.x, spacing.y, spacing.z});
      double path = nz * spacing.z / std::cos(az * M_PI / 180);
      double want = 1 - std::pow(1 - a, path / ref);
      EXPECT_NEAR(img.pixel(32, 32)[3], want, 1e-6) << "spacing z " << spacing.z << " az " << az;
    }
  }
}

// A single opaque voxel: its footprint's alpha-weighted centroid sits where
// image_from_voxel puts the voxel, and its peak is the nearest pixel.
TEST(Renderer, SingleVoxelLandsOnPredictedPixel) {
  for (double az : {0.0, 30.0, 75.0, 160.0, 250.0}) {
    for (double el : {0.0, 25.0, -50.0}) {
      Volume vol = make_volume(21, 17, 13, 0, {1, 1.25, 1.5});
      int x = 14, y = 5, z = 9;
      vol.data[vol.index(x, y, z)] = 255;
      Renderer r(share(vol));
      r.set_transfer_function(step_tf(128, 1.0));
      View v;
      v.azimuth = az;
      v.elevation = el;
      v.width = v.height = 64;
      Image img = r.render(v, RenderOptions{});
      double sa = 0, sc = 0, sr = 0;
      for (int rr = 0; rr < img.height; ++rr)
        for (int cc = 0; cc < img.width; ++cc) {
          double al = img.pixel(cc, rr)[3];
          sa += al;
          sc += al * (cc + 0.5);
          sr += al * (rr + 0.5);
        }
      ASSERT_GT(sa, 0) << "voxel vanished at az " << az << " el " << el;
      Vec3 p = image_from_voxel(v, vol.dims, vol.spacing).apply({double(x), double(y), double(z)});
      EXPECT_NEAR(sc / sa, p.x, 0.35) << "az " << az << " el " << el;
      EXPECT_NEAR(sr / sa, p.y, 0.35) << "az " << az << " el " << el;
    }
  }
}

// Asymmetric phantom: red marker at +x, green at +y, blue at +z. The
// documented convention says where each appears at azimuth 0/90/180/270.
TEST(Renderer, OrientationOfAsymmetricPhantom) {
  Volume vol = make_volume(40, 40, 40, 0);
  fill_box(vol, 33, 38, 18, 22, 18, 22, 80);   // +x: red
  fill_box(vol, 18, 22, 33, 38, 18, 22, 160);  // +y: green
  fill_box(vol, 18, 22, 18, 22, 33, 38, 240);  // +z: blue
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  tf.opacity = {{40, 0}, {41, 1}};
  tf.color = {{0, {1, 0, 0}}, {100, {1, 0, 0}}, {101, {0, 1, 0}}, {200, {0, 1, 0}}, {201, {0, 0, 1}}};
  Renderer r(share(vol));
  r.set_transfer_function(tf);
  // Centroid of pixels dominated by channel ch, relative to the image centre, image-up positive.
  auto centroid = [](const Image& img, int ch, double* dx, double* dy, double* depth_visible) {
    double s = 0, sx = 0, sy = 0;
    for (int rr = 0; rr < img.height; ++rr)
      for (int cc = 0; cc < img.width; ++cc) {
        const float* p = img.pixel(cc, rr);
        double w = p[ch] - std::max(p[(ch + 1) % 3], p[(ch + 2) % 3]);
        if (w <= 0.2) continue;
        s += w;
        sx += w * (cc + 0.5 - img.width / 2.0);
        sy += w * (img.height / 2.0 - (rr + 0.5));
      }
    *depth_visible = s;
    *dx = s > 0 ? sx / s : 0;
    *dy = s > 0 ? sy / s : 0;
  };
  struct Expect {
    double az;
    int right_channel;   // marker that appears on the right (+image x)
    int left_channel;    // marker on the left
  };
  // az 0: +x right, camera on +z. az 90: R_y(90) maps +z to +x (right) and +x to -z (away).
  // az 180: +x left. az 270: +z left.
  for (Expect e : {Expect{0, 0, -1}, Expect{90, 2, -1}, Expect{180, -1, 0}, Expect{270, -1, 2}}) {
    View v;
    v.azimuth = e.az;
    v.width = v.height = 80;
    Image img = r.render(v, RenderOptions{});
    double dx, dy, s;
    if (e.right_channel >= 0) {
      centroid(img, e.right_channel, &dx, &dy, &s);
      ASSERT_GT(s, 0) << "az " << e.az;
      EXPECT_GT(dx, 15) << "az " << e.az << " channel " << e.right_channel << " should be on the right";
      EXPECT_NEAR(dy, 0, 2);
    }
    if (e.left_channel >= 0) {
      centroid(img, e.left_channel, &dx, &dy, &s);
      ASSERT_GT(s, 0) << "az " << e.az;
      EXPECT_LT(dx, -15) << "az " << e.az << " channel " << e.left_channel << " should be on the left";
      EXPECT_NEAR(dy, 0, 2);
    }
    centroid(img, 1, &dx, &dy, &s);  // +y always at the top for an azimuth-only orbit
    ASSERT_GT(s, 0);
    EXPECT_GT(dy, 15) << "az " << e.az << ": +y marker should be at the top";
    EXPECT_NEAR(dx, 0, 2);
  }
  // Elevation 90 turns +y towards the camera and +z to image-down.
  View v;
  v.elevation = 90;
  v.width = v.height = 80;
  Image img = r.render(v, RenderOptions{});
  double dx, dy, s;
  centroid(img, 2, &dx, &dy, &s);
  ASSERT_GT(s, 0);
  EXPECT_LT(dy, -15);
  centroid(img, 0, &dx, &dy, &s);
  ASSERT_GT(s, 0);
  EXPECT_GT(dx, 15);
}

// Early termination at t changes no channel by more than 1 - t (full scale 1), and it does terminate:
// fewer voxels composited on every view of the opaque presets (errors up to 0.198 at t = 0.8 measured),
// on some views of linear-grey (2 of 12: its rays rarely reach alpha 0.8).
TEST(Renderer, EarlyTerminationErrorBounded) {
  auto vol = share(load_volume(test::bundled_dataset()));
  std::map<std::string, int> engaged;  // per preset: (view, t) cases that composited fewer voxels than exact
  for (const char* name : {"ct-skin", "linear-grey", "ct-bone"}) {
    Renderer r(vol);
    r.set_transfer_function(preset(name));
    for (double az : {0.0, 50.0, 90.0, 135.0}) {
      View v;
      v.azimuth = az;
      v.elevation = 20;
      v.width = v.height = 128;
      RenderStats st_exact;
      Image exact = r.render(v, RenderOptions{}, &st_exact);
      for (float t : {0.99f, 0.95f, 0.8f}) {
        RenderOptions o;
        o.ert_threshold = t;
        RenderStats st;
        Image approx = r.render(v, o, &st);
        EXPECT_LE(max_abs_diff(exact, approx), 1.0 - t + 1e-6) << name << " az " << az << " t " << t;
        engaged[name] += st.voxels_composited < st_exact.voxels_composited;
      }
    }
  }
  EXPECT_EQ(engaged["ct-skin"], 12);
  EXPECT_EQ(engaged["ct-bone"], 12);
  EXPECT_GE(engaged["linear-grey"], 1);
}

// Every whole degree of azimuth and elevation (so exactly 45 and 90 too):
// finite images with alpha in [0, 1] and premultiplied colour <= alpha.
TEST(Renderer, WholeDegreeSweepIsFiniteAndBounded) {
  Volume vol = test::make_blobs(12, 10, 14, {1, 1, 2});
  Renderer grey(share(vol)), colour(share(vol));
  grey.set_transfer_function(test::ramp_tf(false, true));
  colour.set_transfer_function(test::ramp_tf(true, false));
  int bad = 0;
  for (int el = -90; el <= 90; ++el)
    for (int az = 0; az < 360; ++az) {
      View v;
      v.azimuth = az;
      v.elevation = el;
      v.width = v.height = 16;
      for (Renderer* r : {&grey, &colour}) {
        Image img = r->render(v, RenderOptions{});
        for (size_t p = 0; p < img.rgba.size(); p += 4) {
          float a = img.rgba[p + 3];
          bool ok = std::isfinite(a) && a >= 0 && a <= 1;
          for (int c = 0; c < 3; ++c) ok = ok && std::isfinite(img.rgba[p + c]) && img.rgba[p + c] >= 0 && img.rgba[p + c] <= a;
          if (!ok && bad++ < 5) ADD_FAILURE() << "bad pixel at az " << az << " el " << el;
        }
      }
    }
  EXPECT_EQ(bad, 0);
}

TEST(Renderer, CachesEncodingAcrossViewsAndReclassifiesOnTfChange) {
  Renderer r(share(test::make_blobs(20, 20, 20)));
  r.set_transfer_function(test::ramp_tf(false, false));
  View v;
  RenderStats st;
  r.render(v, RenderOptions{}, &st);
  EXPECT_GT(st.voxels_composited, 0u);
  v.azimuth = 10;  // same principal axis: nothing re-encoded
  r.render(v, RenderOptions{}, &st);
  EXPECT_EQ(st.encode_ms, 0.0);
  EXPECT_EQ(st.classify_ms, 0.0);
  r.set_transfer_function(test::ramp_tf(true, false));
  r.render(v, RenderOptions{}, &st);
  EXPECT_GT(st.encode_ms, 0.0);
}

// A renderer clears only the intermediate pixels its last frame wrote and warps only
// final pixels with a tap among those (CompositeStats::written): a sequence of views
// whose intermediate images differ in size, channels and blend mode gives, view by
// view, the images of a renderer that renders that view first.
TEST(Renderer, FrameAfterFrameEqualsFirstFrame) {
  Volume vol = test::make_blobs(24, 20, 16, {1, 1.25, 1.5});
  const TransferFunction tfs[] = {test::ramp_tf(false, true), test::ramp_tf(true, false)};
  for (const TransferFunction& tf : tfs) {
    Renderer seq(share(vol));
    seq.set_transfer_function(tf);
    int compared = 0, nonzero = 0;
    for (int n = 0; n < 14; ++n) {
      View v;
      v.azimuth = 37.0 * n;
      v.elevation = n % 3 == 0 ? 50 : -20;
      v.width = n % 4 == 0 ? 48 : 32;
      v.height = 32;
      RenderOptions opt;
      opt.ert_threshold = n % 2 ? 0.95f : 1.0f;
      if (n == 5) opt.blend = BlendMode::mip;           // a projection between composites: the whole image dirty
      if (n == 9) opt.classification = Classification::post;
      Renderer fresh(share(vol));
      fresh.set_transfer_function(tf);
      const Image want = fresh.render(v, opt), got = seq.render(v, opt);
      ASSERT_EQ(got.rgba.size(), want.rgba.size());
      for (size_t p = 0; p < got.rgba.size(); ++p) {
        nonzero += want.rgba[p] != 0;
        ASSERT_EQ(got.rgba[p], want.rgba[p]) << "view " << n << " float " << p;
      }
      ++compared;
    }
    EXPECT_EQ(compared, 14);
    EXPECT_GT(nonzero, 1000);  // the views see the blobs
  }
}

TEST(Renderer, TransparentVolumeCompositesNothing) {
  Renderer r(share(make_volume(30, 30, 30, 5)));
  r.set_transfer_function(step_tf(100, 1.0));
  RenderStats st;
  Image img = r.render(View{}, RenderOptions{}, &st);
  EXPECT_EQ(st.voxels_composited, 0u);
  for (float x : img.rgba) ASSERT_EQ(x, 0.0f);
}

}  // namespace
}  // namespace sw
