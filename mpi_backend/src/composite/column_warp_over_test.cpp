// column_warp_over_test.cpp: the paper's warp-then-`over` order for 2d, measured against the serial renderer.
//
// Ranks are loopback threads. For 2d and 2d-balanced on several Pv x Ph grids,
// scenes and views:
//   - column_warp_over's image is the paper's definition recomputed here from
//     the same partial images (warp each slab with its column's ownership,
//     `over` front to back, add the columns), bit for bit;
//   - its error against the serial renderer is finite and bounded: per channel
//     (premultiplied RGBA in [0, 1]) by e(Pv), e(1) = 0, e(n) = ((1 + e(n-1)) / 2)^2
//     (0.25 for two slabs, 0.39 for three, 0.48 for four; see pixel_error_bound),
//     and by 0.1 on the smooth MR brain data;
//   - with Pv = 1 there is no `over` step and the image is the serial one bit for bit.
// The exact strategy, column_over_merge, runs on the same partial images for
// contrast. The max and mean absolute errors are printed per configuration.
#include <gtest/gtest.h>

#include <cmath>
#include <algorithm>
#include <cstdio>
#include <string>
#include <vector>

#include "comm/loopback_comm.h"
#include "composite/compositor.h"
#include "io/volume_io.h"
#include "mpi/parallel_scene.h"
#include "phantoms.h"
#include "render/warp.h"
#include "test_paths.h"

namespace sw {
namespace {

using test::Frame;
using test::RankState;
using test::Scene;

constexpr double kSmoothBound = 0.1;  // of full scale (1.0), for the MR brain scenes

// Largest per-channel |paper - exact| for a column of n slabs. With bilinear
// weights w_i (sum <= 1), front layer F (alpha a_i) and what lies behind B:
//   W(F) over W(B) - W(F over B) = sum_i w_i a_i (W(B) - B_i),
// at most s (1 - s) <= 1/4 in magnitude for s = sum_i w_i a_i, and the error of
// the layers behind is carried with weight 1 - s:
//   e(n) <= max_s (1 - s)(s + e(n-1)) = ((1 + e(n-1)) / 2)^2,  e(1) = 0.
double pixel_error_bound(int n) {
  double e = 0;
  for (int i = 1; i < n; ++i) e = (1 + e) * (1 + e) / 4;
  return e;
}

// ErrorStats Definition: |parallel - serial| over every channel of every pixel of some frames.
struct ErrorStats {
  double max = 0;           // largest |difference|
  double sum = 0;           // sum of |difference| over all channels
  size_t n = 0;             // channels summed
  double covered_sum = 0;   // the same over pixels where either image has alpha > 0
  size_t covered_n = 0;     // channels of those pixels
  size_t differing = 0;     // pixels with any channel different
  size_t non_finite = 0;    // channels that are NaN or infinite
  int frames = 0;

  void add(const Image& a, const Image& serial) {
    ++frames;
    ASSERT_EQ(a.width, serial.width);
    ASSERT_EQ(a.height, serial.height);
    for (size_t p = 0; p + 3 < a.rgba.size(); p += 4) {
      const bool covered = a.rgba[p + 3] > 0 || serial.rgba[p + 3] > 0;
      bool differs = false;
      for (int c = 0; c < 4; ++c) {
        const float x = a.rgba[p + c];
        if (!std::isfinite(x)) {
          ++non_finite;
          continue;
        }
        const double d = std::fabs(double(x) - double(serial.rgba[p + c]));
        max = std::max(max, d);
        sum += d;
        ++n;
        if (covered) {
          covered_sum += d;
          ++covered_n;
        }
        differs = differs || x != serial.rgba[p + c];
      }
      differing += differs;
    }
  }
  void add(const ErrorStats& o) {
    max = std::max(max, o.max);
    sum += o.sum;
    n += o.n;
    covered_sum += o.covered_sum;
    covered_n += o.covered_n;
    differing += o.differing;
    non_finite += o.non_finite;
    frames += o.frames;
  }
  double mean() const { return n ? sum / n : 0; }
  double covered_mean() const { return covered_n ? covered_sum / covered_n : 0; }
};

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

// Images of one frame, rendered once per rank and composited by both column strategies.
struct FrameImages {
  Image warp_over;                         // column_warp_over on rank 0
  Image over_merge;                        // column_over_merge on rank 0 (exact)
  std::vector<uint64_t> bytes;             // column_warp_over payload bytes per rank
  std::vector<IntermediateImage> partials; // every rank's partial intermediate image
};

// The paper's 2-D compositing (sec. 4.2) computed on one thread from the partial
// images: each slab warped with its column's final-pixel ownership, the column's
// warped images composited front to back (I <- I + (1 - I_alpha) W_i), the
// columns added into a zero image.
Image paper_reference(const Frame& fr, const std::vector<IntermediateImage>& partials) {
  const Partition& p = fr.partition;
  const int W = fr.view.width, H = fr.view.height;
  Image out(W, H);
  for (int j = 0; j < p.grid.cols; ++j) {
    const Module* owner = nullptr;
    std::vector<const Module*> slabs;  // non-empty, front first
    for (const Module& m : p.modules)
      if (m.col == j) {
        if (m.owns_final) owner = &m;
        if (!m.empty) slabs.push_back(&m);
      }
    if (!owner) continue;
    std::stable_sort(slabs.begin(), slabs.end(), [](const Module* a, const Module* b) {
      return a->front_to_back_order != b->front_to_back_order ? a->front_to_back_order < b->front_to_back_order
                                                              : a->rank < b->rank;
    });
    const WarpOwnership own{p.cut_axis == CutAxis::u ? 0 : 1, owner->final_lo, owner->final_hi};
    Image acc(W, H);
    for (const Module* m : slabs) {
      const IntermediateImage& inter = partials[m->rank];
      if (inter.width <= 0 || inter.height <= 0) continue;
      Image warped(W, H);
      warp_intermediate(inter, fr.f, own, warped);
      for (size_t q = 0; q < acc.rgba.size(); q += 4) {
        const float t = 1.0f - acc.rgba[q + 3];
        for (int c = 0; c < 4; ++c) acc.rgba[q + c] += t * warped.rgba[q + c];
      }
    }
    for (size_t q = 0; q < out.rgba.size(); ++q) out.rgba[q] += acc.rgba[q];  // columns are disjoint
  }
  return out;
}

FrameImages run_frame(const Scene& s, const Frame& fr, int P) {
  const CompositeStrategy warp_over = CompositeStrategy::create("column_warp_over");
  const CompositeStrategy over_merge = CompositeStrategy::create("column_over_merge");
  FrameImages out;
  out.bytes.assign(P, 0);
  out.partials.resize(P);
  run_loopback(P, [&](Communicator& comm) {
    RankState st;
    test::render_module_of(comm, s, fr, st);
    out.partials[comm.rank()] = st.partial;
    test::composite_with(comm, fr, warp_over, st);
    out.bytes[comm.rank()] = st.ctx.bytes_sent;
    if (comm.rank() == 0) out.warp_over = st.ctx.image;
    // A second frame on the same buffers must give the same image (partial_final is left zero).
    test::composite_with(comm, fr, warp_over, st);
    if (comm.rank() == 0) {
      EXPECT_TRUE(test::bit_equal(out.warp_over, st.ctx.image)) << "second frame differs";
    }
    test::composite_with(comm, fr, over_merge, st);
    if (comm.rank() == 0) out.over_merge = st.ctx.image;
  });
  return out;
}

struct NamedScene {
  std::string name;              // for the table
  std::unique_ptr<Scene> scene;
  std::vector<View> views;
  bool smooth = false;           // real data with soft opacity (MR brain): error < kSmoothBound
};

// MR brain, every 4th voxel in x and y, every 2nd slice (as compositor_test).
std::shared_ptr<const Volume> mr_brain_small() {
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
}

std::vector<NamedScene> scenes() {
  std::vector<NamedScene> s;
  auto blobs = std::make_shared<const Volume>(test::make_blobs(37, 29, 23, Vec3{1.0, 1.3, 0.8}));
  const std::vector<View> phantom_views = {make_view(0, 0, 0),     make_view(90, 0, 0),   make_view(0, 90, 0),
                                           make_view(30, 0, 0),    make_view(35, 25, 10), make_view(200, -40, 0),
                                           make_view(-60, 15, 30)};
  s.push_back({"blobs grey", std::make_unique<Scene>(blobs, test::ramp_tf(false, false)), phantom_views});
  s.push_back({"blobs colour", std::make_unique<Scene>(blobs, test::ramp_tf(true, false)), phantom_views});
  s.push_back({"blobs shaded", std::make_unique<Scene>(blobs, test::ramp_tf(true, true)), phantom_views});
  s.push_back({"blobs opaque", std::make_unique<Scene>(blobs, test::step_tf(60, 1.0)), phantom_views});
  auto brain = mr_brain_small();
  TransferFunction grey = preset("mr-brain");
  TransferFunction lit = grey;
  lit.shading.enabled = true;
  const std::vector<View> brain_views = {make_view(45, 0, 0, 72, 72, 1.0), make_view(-30, 50, 20, 72, 72, 1.3),
                                         make_view(160, -20, 0, 72, 72, 1.1)};
  s.push_back({"mrbrain grey", std::make_unique<Scene>(brain, grey), brain_views, true});
  s.push_back({"mrbrain shaded", std::make_unique<Scene>(brain, lit), brain_views, true});
  return s;
}

TEST(ColumnWarpOver, ErrorAgainstSerialIsMeasuredAndBounded) {
  const std::vector<Grid> grids = {{1, 4}, {1, 3}, {2, 2}, {3, 1}, {2, 4}, {4, 2}};  // Pv x Ph
  std::vector<NamedScene> sc = scenes();
  double worst_layered = 0;  // largest error over the grids with Pv > 1
  std::printf("[ warp_over ] column_warp_over vs serial: |error| over RGBA channels (full scale 1);\n");
  std::printf("[ warp_over ] mean = over all pixels, covered = over pixels with alpha > 0 in either image;\n");
  std::printf("[ warp_over ] exact = column_over_merge's max on the same partial images; bound e(Pv) =");
  for (int n = 1; n <= 4; ++n) std::printf(" %.3g", pixel_error_bound(n));
  std::printf(" for Pv = 1..4\n");
  std::printf("[ warp_over ] %-12s %-5s %-15s %6s %10s %10s %10s %8s %10s\n", "method", "grid", "scene", "frames",
              "max", "mean", "covered", "diff px", "exact");
  for (const std::string method : {"2d", "2d-balanced"}) {
    for (const Grid& g : grids) {
      const int P = g.rows * g.cols;
      const std::string grid_name = std::to_string(g.rows) + "x" + std::to_string(g.cols);
      ErrorStats total;
      double total_exact = 0;
      for (const NamedScene& ns : sc) {
        ErrorStats st;
        double exact = 0;  // column_over_merge's max
        for (const View& v : ns.views) {
          const std::string what = method + " " + grid_name + " " + ns.name + " az " + std::to_string(v.azimuth);
          SCOPED_TRACE(what);
          Frame fr = test::make_frame(*ns.scene, v, method, P, g);
          ASSERT_EQ(fr.partition.grid.rows, g.rows);
          ASSERT_EQ(fr.partition.grid.cols, g.cols);
          ASSERT_EQ(fr.partition.compositing, Compositing::over_then_merge);
          const Image serial = test::serial_image(*ns.scene, v);
          FrameImages im = run_frame(*ns.scene, fr, P);
          EXPECT_TRUE(test::bit_equal(im.warp_over, paper_reference(fr, im.partials)))
              << "not the paper's warp-then-over image";
          ErrorStats one;
          one.add(im.warp_over, serial);
          EXPECT_EQ(one.non_finite, 0u);
          EXPECT_LE(one.max, pixel_error_bound(g.rows) + 1e-5);
          if (ns.smooth) {
            EXPECT_LT(one.max, kSmoothBound);
          }
          if (g.rows == 1) {
            EXPECT_TRUE(test::bit_equal(im.warp_over, serial)) << "Pv = 1 must be exact; max " << one.max;
          }
          for (int r = 0; r < P; ++r)
            if (fr.partition.modules[r].empty) {
              EXPECT_EQ(im.bytes[r], 0u) << "empty module " << r << " sent bytes";
            }
          exact = std::max(exact, test::max_abs_diff(im.over_merge, serial));
          st.add(one);
        }
        EXPECT_LE(exact, 1e-6) << "column_over_merge is exact";
        std::printf("[ warp_over ] %-12s %-5s %-15s %6d %10.3g %10.3g %10.3g %8zu %10.3g\n", method.c_str(),
                    grid_name.c_str(), ns.name.c_str(), st.frames, st.max, st.mean(), st.covered_mean(),
                    st.differing, exact);
        total.add(st);
        total_exact = std::max(total_exact, exact);
      }
      std::printf("[ warp_over ] %-12s %-5s %-15s %6d %10.3g %10.3g %10.3g %8zu %10.3g\n", method.c_str(),
                  grid_name.c_str(), "ALL", total.frames, total.max, total.mean(), total.covered_mean(),
                  total.differing, total_exact);
      if (g.rows > 1) worst_layered = std::max(worst_layered, total.max);
    }
  }
  // The test exercises the inexact order: some layered grid must differ from serial.
  EXPECT_GT(worst_layered, 0.0);
}

// P = 1 (grid 1 x 1) communicates nothing and is the serial image.
TEST(ColumnWarpOver, SingleRankIsSerial) {
  auto vol = std::make_shared<const Volume>(test::make_blobs(21, 17, 13));
  Scene scene(vol, test::ramp_tf(true, true));
  const View v = make_view(35, 25, 10, 40, 36);
  Frame fr = test::make_frame(scene, v, "2d", 1, Grid{1, 1});
  FrameImages im = run_frame(scene, fr, 1);
  EXPECT_TRUE(test::bit_equal(im.warp_over, test::serial_image(scene, v)));
  EXPECT_EQ(im.bytes[0], 0u);
}

// Grids taller than the volume's work: empty slabs send nothing and the image stays bounded.
TEST(ColumnWarpOver, EmptyModulesSendNothing) {
  Volume v = test::make_volume(3, 3, 3, 0);
  test::fill_box(v, 0, 3, 0, 3, 0, 3, 200);
  v.data[v.index(1, 1, 1)] = 90;
  auto vol = std::make_shared<const Volume>(std::move(v));
  Scene scene(vol, test::ramp_tf(true, false));
  int empty_seen = 0;
  for (const Grid& g : {Grid{4, 2}, Grid{8, 1}, Grid{2, 4}})
    for (const View& view : {make_view(0, 0, 0, 24, 24, 1.0), make_view(35, 25, 10, 24, 24, 1.0)}) {
      Frame fr = test::make_frame(scene, view, "2d", 8, g);
      FrameImages im = run_frame(scene, fr, 8);
      const Image serial = test::serial_image(scene, view);
      EXPECT_TRUE(test::bit_equal(im.warp_over, paper_reference(fr, im.partials)));
      ErrorStats st;
      st.add(im.warp_over, serial);
      EXPECT_EQ(st.non_finite, 0u);
      EXPECT_LE(st.max, pixel_error_bound(g.rows) + 1e-5);
      for (int r = 0; r < 8; ++r)
        if (fr.partition.modules[r].empty) {
          ++empty_seen;
          EXPECT_EQ(im.bytes[r], 0u) << "empty module " << r;
        }
    }
  EXPECT_GT(empty_seen, 0);
}

}  // namespace
}  // namespace sw
