// compositor_test.cpp: every partition method x every strategy that can combine it, at P = 1..8, equals serial.
//
// Ranks are loopback threads. Each frame renders every rank's module once and
// runs every strategy that supports the partition on the same partial images.
// Merge partitions (sheared, 1d, 1d-balanced, and 2d columns of one slab) must
// give the serial renderer's image bit for bit; the `over` ones within 1e-6.
#include <gtest/gtest.h>

#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <map>
#include <mutex>

#include "comm/loopback_comm.h"
#include "composite/compositor.h"
#include "io/volume_io.h"
#include "mpi/parallel_scene.h"
#include "phantoms.h"
#include "test_paths.h"

namespace sw {
namespace {

using test::Frame;
using test::RankState;
using test::Scene;

constexpr double kOverTolerance = 1e-6;  // `over` regrouped in float
// average's sums regrouped in float: a sum of n <= 40 positive samples is off by at
// most n * 2^-24 relative, 6e-4 class units at the largest class (255), and the
// ramp's colour and opacity change by less than 1/128 per class: below 5e-6 (measured
// 6e-8); the bound leaves margin.
constexpr double kAverageTolerance = 4e-5;

// Largest difference seen per (method, strategy), printed at the end of the suite.
struct DiffTable {
  std::mutex mu;
  std::map<std::string, double> worst;  // "method / strategy" -> max |parallel - serial|
  std::map<std::string, int> frames;    // frames compared
  void add(const std::string& key, double d) {
    std::lock_guard<std::mutex> lock(mu);
    worst[key] = std::max(worst[key], d);
    ++frames[key];
  }
  ~DiffTable() {
    if (worst.empty()) return;
    std::printf("[ compositor ] max |parallel - serial| per method / strategy (frames):\n");
    for (auto& w : worst) std::printf("[ compositor ]   %-32s %.3g (%d)\n", w.first.c_str(), w.second, frames[w.first]);
  }
};
DiffTable& diff_table() {
  static DiffTable t;
  return t;
}

std::vector<CompositeStrategy> strategies_for(const Partition& p) {
  std::vector<CompositeStrategy> s;
  for (const std::string& name : composite_strategy_names()) {
    if (!composite_strategy_exact(name)) continue;  // measured in column_warp_over_test.cpp
    CompositeStrategy c = CompositeStrategy::create(name);
    if (c.supports(p.compositing)) s.push_back(c);
  }
  return s;
}

// Outputs of one frame: per strategy the rank-0 image and every rank's bytes.
struct FrameResult {
  std::vector<std::string> names;            // strategies run
  std::vector<Image> images;                 // rank 0's image per strategy
  std::vector<std::vector<uint64_t>> bytes;  // [strategy][rank] payload bytes sent
};

FrameResult run_frame(const Scene& s, const Frame& fr, int P, ModuleRenderOptions opt = {}, Projection proj = {}) {
  std::vector<CompositeStrategy> strat = strategies_for(fr.partition);
  FrameResult res;
  for (auto& c : strat) res.names.push_back(c.name);
  res.images.resize(strat.size());
  res.bytes.assign(strat.size(), std::vector<uint64_t>(P, 0));
  run_loopback(P, [&](Communicator& comm) {
    RankState st;
    st.ctx.projection = proj;
    test::render_module_of(comm, s, fr, st, opt);
    for (size_t i = 0; i < strat.size(); ++i) {
      test::composite_with(comm, fr, strat[i], st);
      res.bytes[i][comm.rank()] = st.ctx.bytes_sent;
      if (comm.rank() == 0) res.images[i] = st.ctx.image;
    }
  });
  return res;
}

// Checks one frame against the serial image; returns the largest difference. A
// projection (render/blend.h) merges mip and minip by max, exact for every method,
// and average's sums regrouped in float where slabs meet.
double check_frame(const Scene& s, const Frame& fr, int P, const Image& serial, const std::string& what,
                   Projection proj = {}) {
  SCOPED_TRACE(what);
  ModuleRenderOptions opt;
  opt.blend = proj.mode;
  FrameResult res = run_frame(s, fr, P, opt, proj);
  const bool exact = test::merges_exactly(fr.partition) || proj.mode == BlendMode::mip || proj.mode == BlendMode::minip;
  EXPECT_FALSE(res.names.empty());
  double worst = 0;
  for (size_t i = 0; i < res.names.size(); ++i) {
    SCOPED_TRACE("strategy " + res.names[i]);
    const double d = test::max_abs_diff(res.images[i], serial);
    worst = std::max(worst, d);
    diff_table().add(std::string(is_projection(proj.mode) ? blend_mode_name(proj.mode) + std::string(" ") : "") +
                         fr.partition.method + " / " + res.names[i], d);
    if (exact)
      EXPECT_TRUE(test::bit_equal(res.images[i], serial)) << "max diff " << d;
    else
      EXPECT_LE(d, proj.mode == BlendMode::average ? kAverageTolerance : kOverTolerance);
    for (int r = 0; r < P; ++r) {
      if (P == 1) {
        EXPECT_EQ(res.bytes[i][r], 0u) << "P = 1 communicates";
      }
      if (fr.partition.modules[r].empty) {
        EXPECT_EQ(res.bytes[i][r], 0u) << "empty module " << r << " sent bytes";
      }
    }
  }
  return worst;
}

View make_view(double azimuth, double elevation, double roll, int w = 64, int h = 56, double zoom = 1.2) {
  View v;
  v.azimuth = azimuth;
  v.elevation = elevation;
  v.roll = roll;
  v.width = w;
  v.height = h;
  v.zoom = zoom;
  return v;
}

// Rotation about y by `a` degrees gives voxel-space direction (sin a / s_x, 0, cos a / s_z)
// (up to sign), so |shear_i| = tan(a) s_z / s_x: this view has |shear| = t along the cut axis.
View view_with_shear(double t, Vec3 spacing) {
  const double a = std::atan(t * spacing.x / spacing.z) * 180.0 / M_PI;
  return make_view(a, 0, 0);
}

struct NamedView {
  std::string name;  // for traces
  View view;
};

// The principal axes, the 45 degree tie in voxel space, two oblique views.
std::vector<NamedView> standard_views(Vec3 spacing) {
  return {{"axis z", make_view(0, 0, 0)},
          {"axis x", make_view(90, 0, 0)},
          {"axis y", make_view(0, 90, 0)},
          {"45 deg", view_with_shear(1.0, spacing)},
          {"oblique", make_view(35, 25, 10)},
          {"oblique back", make_view(200, -40, 0)}};
}

std::string sanitize(std::string s) {
  for (char& c : s)
    if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
  return s;
}

// The phantom: 37 x 29 x 23 blobs, anisotropic spacing; grey, colour and shaded colour ramps, an opaque step.
const std::vector<std::unique_ptr<Scene>>& phantom_scenes() {
  static std::vector<std::unique_ptr<Scene>> scenes = [] {
    auto vol = std::make_shared<const Volume>(test::make_blobs(37, 29, 23, Vec3{1.0, 1.3, 0.8}));
    std::vector<std::unique_ptr<Scene>> s;
    s.push_back(std::make_unique<Scene>(vol, test::ramp_tf(false, false)));
    s.push_back(std::make_unique<Scene>(vol, test::ramp_tf(true, false)));
    s.push_back(std::make_unique<Scene>(vol, test::ramp_tf(true, true)));
    s.push_back(std::make_unique<Scene>(vol, test::step_tf(60, 1.0)));  // opaque: pixels reach alpha 1 exactly
    return s;
  }();
  return scenes;
}

class EveryMethod : public ::testing::TestWithParam<std::string> {};

TEST_P(EveryMethod, PhantomMatchesSerialAtEveryP) {
  const std::string method = GetParam();
  const Vec3 spacing{1.0, 1.3, 0.8};
  std::vector<NamedView> views = standard_views(spacing);
  for (const auto& scene : phantom_scenes()) {
    const char* tf_name = scene->shaded ? "shaded" : scene->tf.name == "test-step" ? "opaque" : scene->table.grey ? "grey" : "colour";
    // Serial images per view, shared by every P.
    std::vector<Image> serial;
    for (const NamedView& v : views) serial.push_back(test::serial_image(*scene, v.view));
    for (int P : {1, 2, 3, 4, 5, 7, 8}) {
      for (size_t n = 0; n < views.size(); ++n) {
        Frame fr = test::make_frame(*scene, views[n].view, method, P);
        check_frame(*scene, fr, P, serial[n],
                    method + " P=" + std::to_string(P) + " " + views[n].name + " " + tf_name);
      }
      // The case boundary tan(theta) = 2/P (|shear| <= 1, so P >= 2).
      if (P >= 2) {
        View b = view_with_shear(2.0 / P, spacing);
        Frame fr = test::make_frame(*scene, b, method, P);
        if (method == "1d" && P >= 3) {
          EXPECT_EQ(fr.partition.pcase, PartitionCase::exact) << "tan " << fr.partition.tan_theta << " P " << P;
          EXPECT_NEAR(fr.partition.tan_theta, 2.0 / P, 1e-12);
        }
        check_frame(*scene, fr, P, test::serial_image(*scene, b),
                    method + " P=" + std::to_string(P) + " tan=2/P " + tf_name);
      }
    }
  }
}

// Blend modes at every P: mip and average on the colour ramp (mip skips what lies below
// its first visible class), minip on the phantom inverted (bright air, skipped) with only
// low values visible. Every method and strategy, against the serial renderer.
TEST_P(EveryMethod, BlendModesMatchSerialAtEveryP) {
  const std::string method = GetParam();
  const Vec3 spacing{1.0, 1.3, 0.8};
  Volume inverted = test::make_blobs(37, 29, 23, spacing);
  for (float& v : inverted.data) v = 255 - v;
  TransferFunction low = test::ramp_tf(true, false);
  low.opacity = {{0, 0.8}, {200, 0.3}, {200.5, 0.0}};
  const Scene minip_scene(std::make_shared<const Volume>(std::move(inverted)), low);
  const std::vector<NamedView> all = standard_views(spacing);
  const std::vector<NamedView> views = {all[0], all[3], all[4], all[5]};  // axis z, 45 deg, the obliques
  for (BlendMode m : {BlendMode::mip, BlendMode::minip, BlendMode::average}) {
    const Scene& scene = m == BlendMode::minip ? minip_scene : *phantom_scenes()[1];
    RenderOptions ro;
    ro.blend = m;
    for (const NamedView& v : views) {
      const Image serial = test::serial_image(scene, v.view, ro);
      double visible = 0;
      for (size_t n = 3; n < serial.rgba.size(); n += 4) visible += serial.rgba[n] > 0;
      EXPECT_GT(visible, serial.rgba.size() / 4 / 10) << blend_mode_name(m) << " " << v.name << ": nearly empty";
      for (int P : {1, 2, 3, 4, 7, 8}) {
        Frame fr = test::make_frame(scene, v.view, method, P);
        build_projection_tables(m, scene.table, &fr.tables);
        check_frame(scene, fr, P, serial,
                    method + " " + blend_mode_name(m) + " P=" + std::to_string(P) + " " + v.name,
                    Projection{m, &scene.table, 0});
      }
    }
  }
}

// MR brain, every 4th voxel in x and y, every 2nd slice: 64 x 64 x 55, spacing 4 x 4 x 4.
std::shared_ptr<const Volume> mr_brain_small() {
  static std::shared_ptr<const Volume> vol = [] {
    Volume full = load_volume(test::shared_data() + "/mrbrain.json");
    Volume v;
    v.dims = {full.dims[0] / 4, full.dims[1] / 4, (full.dims[2] + 1) / 2};
    v.spacing = {full.spacing.x * 4, full.spacing.y * 4, full.spacing.z * 2};
    v.dtype = full.dtype;
    v.name = "mrbrain-small";
    v.data.resize(v.voxel_count());
    for (int z = 0; z < v.dims[2]; ++z)
      for (int y = 0; y < v.dims[1]; ++y)
        for (int x = 0; x < v.dims[0]; ++x) v.data[v.index(x, y, z)] = full.at(4 * x, 4 * y, 2 * z);
    update_value_range(v);
    return std::make_shared<const Volume>(std::move(v));
  }();
  return vol;
}

TEST_P(EveryMethod, MrBrainMatchesSerial) {
  const std::string method = GetParam();
  auto vol = mr_brain_small();
  TransferFunction grey = preset("mr-brain");
  TransferFunction lit = grey;
  lit.shading.enabled = true;
  for (const TransferFunction& tf : {grey, lit}) {
    Scene scene(vol, tf);
    for (const View& v : {make_view(45, 0, 0, 72, 72, 1.0), make_view(-30, 50, 20, 72, 72, 1.3)}) {
      Image serial = test::serial_image(scene, v);
      for (int P : {1, 2, 3, 5, 8}) {
        Frame fr = test::make_frame(scene, v, method, P);
        check_frame(scene, fr, P, serial,
                    method + " mrbrain P=" + std::to_string(P) + " az " + std::to_string(v.azimuth) +
                        (scene.shaded ? " shaded" : " grey"));
      }
    }
  }
}

// The methods whose images are the serial renderer's bit for bit: disjoint
// full-depth strips, and the 2d ones on the one-row grids the paper's Ph gives
// at P = 2 and 5 here. slice and volume composite with `over` (within 1e-6).
const std::vector<std::string> kExactMergeMethods = {"sheared", "1d", "1d-balanced", "2d", "2d-balanced"};

class MergeMethod : public ::testing::TestWithParam<std::string> {};

// Early termination and an opacity threshold change nothing per pixel for the
// merge methods: each strip composites exactly the serial pixels' slices.
TEST_P(MergeMethod, MergeMethodsStayExactWithEarlyTermination) {
  const std::string method = GetParam();
  const Scene& scene = *phantom_scenes()[1];
  RenderOptions ro;
  ro.ert_threshold = 0.7f;
  ro.min_opacity = 0.02f;
  ModuleRenderOptions mo;
  mo.ert_threshold = ro.ert_threshold;
  mo.min_opacity = ro.min_opacity;
  for (const View& v : {make_view(35, 25, 10), make_view(200, -40, 0)}) {
    Image serial = test::serial_image(scene, v, ro);
    for (int P : {2, 5}) {
      Frame fr = test::make_frame(scene, v, method, P);
      ASSERT_TRUE(test::merges_exactly(fr.partition)) << method << " P=" << P << " grid " << fr.partition.grid.rows
                                                      << "x" << fr.partition.grid.cols;
      FrameResult res = run_frame(scene, fr, P, mo);
      ASSERT_FALSE(res.names.empty()) << method << " P=" << P << ": no strategy ran";
      for (size_t i = 0; i < res.names.size(); ++i)
        EXPECT_TRUE(test::bit_equal(res.images[i], serial)) << method << " P=" << P << " " << res.names[i];
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Compositor, EveryMethod, ::testing::ValuesIn(partition_method_names()),
                         [](const ::testing::TestParamInfo<std::string>& i) { return sanitize(i.param); });
INSTANTIATE_TEST_SUITE_P(Compositor, MergeMethod, ::testing::ValuesIn(kExactMergeMethods),
                         [](const ::testing::TestParamInfo<std::string>& i) { return sanitize(i.param); });

// A 3 x 3 x 3 volume at P = 8: most modules are empty; they render nothing, send nothing.
TEST(Compositor, EmptyModulesWorkAndSendNothing) {
  Volume v = test::make_volume(3, 3, 3, 0);
  test::fill_box(v, 0, 3, 0, 3, 0, 3, 200);
  v.data[v.index(1, 1, 1)] = 90;
  auto vol = std::make_shared<const Volume>(std::move(v));
  Scene scene(vol, test::ramp_tf(true, false));
  int empty_seen = 0;  // empty modules met
  for (const std::string& method : partition_method_names())
    for (const View& view : {make_view(0, 0, 0, 24, 24, 1.0), make_view(35, 25, 10, 24, 24, 1.0)}) {
      Image serial = test::serial_image(scene, view);
      Frame fr = test::make_frame(scene, view, method, 8);
      for (const Module& m : fr.partition.modules) empty_seen += m.empty;
      check_frame(scene, fr, 8, serial, method + " 3x3x3 P=8");
    }
  EXPECT_GT(empty_seen, 0);
}

// Nothing visible: every rank's partial image is empty and no pixel moves.
TEST(Compositor, TransparentVolumeSendsNothing) {
  auto vol = std::make_shared<const Volume>(test::make_blobs(12, 10, 9));
  Scene scene(vol, test::step_tf(300, 0.5));  // above every value: all transparent
  for (const std::string& method : partition_method_names()) {
    Frame fr = test::make_frame(scene, make_view(35, 25, 10, 32, 32), method, 5);
    FrameResult res = run_frame(scene, fr, 5);
    for (size_t i = 0; i < res.names.size(); ++i) {
      for (uint64_t b : res.bytes[i]) EXPECT_EQ(b, 0u) << method << " " << res.names[i];
      for (float x : res.images[i].rgba) ASSERT_EQ(x, 0.0f);
    }
  }
}

// A second frame of the same partition re-encodes nothing and gives the same image.
TEST(Compositor, SecondFrameReusesEncodingAndBuffers) {
  const Scene& scene = *phantom_scenes()[2];
  for (const std::string& method : partition_method_names()) {
    Frame fr = test::make_frame(scene, make_view(35, 25, 10), method, 4);
    run_loopback(4, [&](Communicator& comm) {
      RankState st;
      CompositeStrategy automatic = CompositeStrategy::create("automatic");
      test::render_module_of(comm, scene, fr, st);
      test::composite_with(comm, fr, automatic, st);
      Image first = st.ctx.image;
      const bool had_work = !fr.partition.modules[comm.rank()].empty;
      EXPECT_EQ(st.render_stats.encoded, had_work);
      test::render_module_of(comm, scene, fr, st);
      EXPECT_FALSE(st.render_stats.encoded) << method << " rank " << comm.rank();
      test::composite_with(comm, fr, automatic, st);
      if (comm.rank() == 0) {
        EXPECT_TRUE(test::bit_equal(first, st.ctx.image)) << method;
      }
    });
  }
}

// The merge warps only final pixels with a tap in the partial image's content
// (CompositeContext::partial_content): with spans that hold every non-zero pixel,
// the float and the 8-bit images are the ones without spans, bit for bit; with no
// content at all, nothing is warped (the spans are read, not ignored).
TEST(Compositor, MergeWarpsOnlyThePartialsContent) {
  const Scene& scene = *phantom_scenes()[2];
  // A coloured background (its frame filled pixel by pixel), white and none (filled byte by byte).
  const Vec3 coloured{0.2, 0.3, 0.4}, white{1, 1, 1};
  std::atomic<int> content_pixels{0};  // non-zero partial pixels the spans were made of (every rank)
  for (const char* method : {"1d-balanced", "1d", "sheared"})
    for (int P : {1, 2, 3}) {
      Frame fr = test::make_frame(scene, make_view(35, 25, 10), method, P);
      run_loopback(P, [&](Communicator& comm) {
        RankState st;
        test::render_module_of(comm, scene, fr, st);
        const IntermediateImage& img = st.partial;
        RowSpans tight, none;  // each row's non-zero pixels; no pixel
        tight.none(img.height);
        none.none(img.height);
        for (int y = 0; y < img.height; ++y)
          for (int x = 0; x < img.width; ++x)
            for (int c = 0; c < img.channels; ++c)
              if (img.row(y)[size_t(x) * img.channels + c] != 0.0f) {
                tight.lo[y] = std::min(tight.lo[y], x);
                tight.hi[y] = std::max(tight.hi[y], x + 1);
              }
        CompositeStrategy merge = CompositeStrategy::create("merge_gatherv");
        for (int mode = 0; mode < 4; ++mode) {
          const bool rgba8 = mode > 0;
          const Vec3* background = mode == 1 ? &coloured : mode == 2 ? &white : nullptr;
          SCOPED_TRACE(std::string(method) + " P=" + std::to_string(P) + (rgba8 ? " rgba8" : " float") +
                       " background " + std::to_string(mode));
          st.ctx.want_rgba8 = rgba8;
          st.ctx.background = background;
          Image want_image, got_image, none_image;
          std::vector<uint8_t> want8, got8, none8;
          for (const RowSpans* content : std::vector<const RowSpans*>{nullptr, &tight, &none}) {
            st.ctx.partial_content = content;
            test::composite_with(comm, fr, merge, st);
            if (comm.rank() != 0) continue;
            ASSERT_EQ(st.ctx.rgba8_ready, rgba8);
            (content == nullptr ? want_image : content == &tight ? got_image : none_image) = st.ctx.image;
            (content == nullptr ? want8 : content == &tight ? got8 : none8) = st.ctx.rgba8;
          }
          if (comm.rank() != 0) continue;
          if (rgba8) {
            EXPECT_EQ(got8, want8);
            ASSERT_EQ(none8.size(), size_t(fr.view.width) * fr.view.height * 4);
            EXPECT_NE(none8, want8);
            uint8_t fill[4];
            const float zero[4] = {0, 0, 0, 0};
            rgba8_from_pixels(zero, 1, background, fill);
            for (size_t n = 0; n < none8.size(); ++n) ASSERT_EQ(none8[n], fill[n % 4]) << "byte " << n;
          } else {
            EXPECT_TRUE(test::bit_equal(got_image, want_image));
            EXPECT_FALSE(test::bit_equal(none_image, want_image));
            for (float x : none_image.rgba) ASSERT_EQ(x, 0.0f);
          }
        }
        st.ctx.partial_content = nullptr;
        for (int y = 0; y < img.height; ++y) content_pixels += std::max(0, tight.hi[y] - tight.lo[y]);
      });
    }
  EXPECT_GT(content_pixels, 0);
}

// The merge strategies take each rank's carry (CompositeContext::append_carry) to rank 0 in the
// message of its pixels, empty modules and all, without changing a pixel; a strategy that does
// not carry says so (carry_delivered false), so the caller gathers its figures itself.
TEST(Compositor, MergeCarriesEachRanksBytesToRankZeroWithItsPixels) {
  const Scene& scene = *phantom_scenes()[2];
  for (const char* method : {"1d-balanced", "sheared", "volume"})
    for (int P : {1, 2, 3, 4, 8}) {
      Frame fr = test::make_frame(scene, make_view(35, 25, 10), method, P);
      const bool merge = fr.partition.compositing == Compositing::merge;
      run_loopback(P, [&](Communicator& comm) {
        RankState st;
        test::render_module_of(comm, scene, fr, st);
        CompositeStrategy automatic = CompositeStrategy::create("automatic");
        for (bool rgba8 : {false, true}) {
          SCOPED_TRACE(std::string(method) + " P=" + std::to_string(P) + (rgba8 ? " rgba8" : " float"));
          st.ctx.want_rgba8 = rgba8;
          st.ctx.append_carry = nullptr;
          test::composite_with(comm, fr, automatic, st);
          const Image plain = st.ctx.image;
          const std::vector<uint8_t> plain8 = st.ctx.rgba8;
          EXPECT_FALSE(st.ctx.carry_delivered);
          const int me = comm.rank();
          st.ctx.append_carry = [me](const CompositeContext&, std::vector<uint8_t>& out) {
            for (int n = 0; n <= me; ++n) out.push_back(static_cast<uint8_t>(100 + me));  // me + 1 bytes
          };
          test::composite_with(comm, fr, automatic, st);
          EXPECT_EQ(st.ctx.carry_delivered, merge && P > 1);
          if (me == 0 && merge && P > 1) {
            ASSERT_EQ(st.ctx.carried.size(), size_t(P));
            for (int q = 1; q < P; ++q)
              EXPECT_EQ(st.ctx.carried[q], std::vector<uint8_t>(size_t(q + 1), uint8_t(100 + q))) << "rank " << q;
          }
          if (me == 0 && rgba8) {
            EXPECT_EQ(st.ctx.rgba8, plain8);
          }
          if (me == 0 && !rgba8) {
            EXPECT_TRUE(test::bit_equal(st.ctx.image, plain));
          }
        }
        st.ctx.append_carry = nullptr;
      });
    }
}

TEST(Compositor, SelectRejectsUnknownAndUnsupported) {
  EXPECT_THROW(CompositeStrategy::create("tree"), std::invalid_argument);
  try {
    CompositeStrategy::create("nope");
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("binary_swap"), std::string::npos);  // lists the valid names
  }
  EXPECT_FALSE(CompositeStrategy::create("merge_gatherv").supports(Compositing::binary_swap));
  EXPECT_FALSE(CompositeStrategy::create("over_gather").supports(Compositing::merge));
  EXPECT_TRUE(CompositeStrategy::create("automatic").supports(Compositing::over_then_merge));
  const Scene& scene = *phantom_scenes()[0];
  Frame fr = test::make_frame(scene, make_view(35, 25, 10), "slice", 2);
  EXPECT_THROW(run_loopback(2,
                            [&](Communicator& comm) {
                              RankState st;
                              test::render_module_of(comm, scene, fr, st);
                              test::composite_with(comm, fr, CompositeStrategy::create("merge_gatherv"), st);
                            }),
               std::invalid_argument);
  std::vector<std::string> names = composite_strategy_names();
  EXPECT_EQ(names.size(), 6u);
}

// The automatic policy: each compositing kind maps to its own strategy.
TEST(Compositor, AutomaticFollowsTheCompositingKind) {
  EXPECT_EQ(composite_strategy_for(Compositing::merge), CompositeStrategy::create("merge_gatherv").run);
  EXPECT_EQ(composite_strategy_for(Compositing::over), CompositeStrategy::create("over_gather").run);
  EXPECT_EQ(composite_strategy_for(Compositing::binary_swap), CompositeStrategy::create("binary_swap").run);
  EXPECT_EQ(composite_strategy_for(Compositing::over_then_merge), CompositeStrategy::create("column_over_merge").run);
}

}  // namespace
}  // namespace sw
