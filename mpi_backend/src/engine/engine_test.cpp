// engine_test.cpp: the distributed engine (home slabs, exchange, module render, compositing)
// reproduces the serial renderer, on loopback ranks, over an orbit that crosses principal axes.
#include "engine/engine.h"

#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <set>

#include <spng.h>
#include <webp/decode.h>

#include "comm/loopback_comm.h"
#include "engine/frame_memory.h"
#include "phantoms.h"
#include "io/image_io.h"
#include "io/volume_io.h"
#include "render/renderer.h"

namespace sw {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// Writes a u8 phantom as raw + JSON sidecar; returns its folder.
std::string write_phantom(const Volume& v, const std::string& name) {
  fs::path dir = fs::temp_directory_path() / ("sw-engine-test-" + std::to_string(::getpid()));
  fs::create_directories(dir);
  std::vector<uint8_t> bytes(v.data.begin(), v.data.end());
  std::ofstream(dir / (name + ".u8.raw"), std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  json meta = {{"file", name + ".u8.raw"}, {"dims", v.dims}, {"dtype", "uint8"}, {"endianness", "little"},
               {"spacing", {v.spacing.x, v.spacing.y, v.spacing.z}}};
  std::ofstream(dir / (name + ".json")) << meta.dump();
  return dir.string();
}

struct Frame {
  json header;
  std::vector<unsigned char> payload;
};

struct RunOptions {
  Residency residency = Residency::automatic;  // where the voxels live
  size_t memory_limit = size_t(1) << 33;       // per rank
  bool modules_ahead = true;                   // EngineSettings::modules_ahead
  bool grow_stores = true;                     // EngineSettings::grow_stores
};

// Runs the requests on P loopback ranks; returns rank 0's replies.
std::vector<Frame> run_engine(int P, const std::string& dir, const std::vector<json>& requests, RunOptions o = {}) {
  std::vector<Frame> frames(requests.size());
  run_loopback(P, [&](Communicator& comm) {
    EngineSettings s;
    s.catalog.dirs = {dir};
    s.memory_limit_bytes = o.memory_limit;
    s.residency = o.residency;
    s.modules_ahead = o.modules_ahead;
    s.grow_stores = o.grow_stores;
    Engine engine(comm, s);
    for (size_t n = 0; n < requests.size(); ++n) {
      Reply r = engine.handle(parse_request(requests[n], P));
      if (comm.rank() == 0) frames[n] = {r.header, r.payload};
    }
  });
  return frames;
}

// Both residencies.
const RunOptions kResidencies[] = {{Residency::distributed}, {Residency::replicated}};
std::string label(const RunOptions& o) { return residency_name(o.residency); }

double max_diff(const std::vector<unsigned char>& a, const std::vector<unsigned char>& b) {
  EXPECT_EQ(a.size(), b.size());
  const float* x = reinterpret_cast<const float*>(a.data());
  const float* y = reinterpret_cast<const float*>(b.data());
  double m = 0;
  for (size_t n = 0; n < std::min(a.size(), b.size()) / 4; ++n) m = std::max(m, double(std::fabs(x[n] - y[n])));
  return m;
}

json tf_json(const TransferFunction& tf) { return transfer_function_to_json(tf); }

// The 40 x 36 view at {azimuth, elevation} that the requests below ask for.
View test_view(const std::array<double, 2>& az_el) {
  View v;
  v.azimuth = az_el[0];
  v.elevation = az_el[1];
  v.width = 40;
  v.height = 36;
  return v;
}

TEST(Engine, ParallelEqualsSerialOverAnOrbitForEveryMethod) {
  Volume vol = test::make_blobs(29, 23, 19, {1, 1.2, 1.5});
  vol.value_range = {0, 255};
  const std::string dir = write_phantom(vol, "blobs");
  Volume loaded = load_volume(dir + "/blobs.json");  // the serial reference sees what the ranks read
  TransferFunction tf = test::ramp_tf(true, true);
  Renderer serial(std::make_shared<Volume>(loaded));
  serial.set_transfer_function(tf);
  // Views on all three principal axes, 45-degree ties, an axis change mid-orbit,
  // and (per P) the 1-D case boundary tan(theta) = 2/P (shear along u = tan(azimuth)).
  for (const std::string& method : partition_method_names()) {
    for (int P : {1, 2, 3, 4, 7, 8}) {
     for (const RunOptions& mode : kResidencies) {
      std::vector<std::array<double, 2>> views = {{0, 0},   {20, 10}, {44, 10},   {45, 0},   {60, 15},
                                                  {90, 0},  {135, 45}, {170, 80}, {250, -30}};
      if (P >= 2) views.push_back({std::atan(2.0 / P) * 180 / M_PI, 0});
      std::vector<json> reqs;
      for (const auto& v : views)
        reqs.push_back({{"v", 1}, {"type", "render"}, {"id", reqs.size()}, {"dataset", "blobs"},
                        {"view", {{"azimuth", v[0]}, {"elevation", v[1]}}}, {"width", 40}, {"height", 36},
                        {"transfer_function", tf_json(tf)}, {"method", method}, {"format", "float"}});
      std::vector<Frame> frames = run_engine(P, dir, reqs, mode);
      const bool merge = method == "1d" || method == "sheared" || method == "1d-balanced";
      for (size_t n = 0; n < reqs.size(); ++n) {
        SCOPED_TRACE(method + " P=" + std::to_string(P) + " " + label(mode) + " az=" + std::to_string(views[n][0]) +
                     " el=" + std::to_string(views[n][1]));
        ASSERT_TRUE(frames[n].header["ok"].get<bool>()) << frames[n].header.dump();
        View v;
        v.azimuth = views[n][0];
        v.elevation = views[n][1];
        v.width = 40;
        v.height = 36;
        std::vector<unsigned char> want = encode_image(serial.render(v, RenderOptions{}), ImageFormat::raw_float);
        double d = max_diff(frames[n].payload, want);
        if (merge) EXPECT_EQ(d, 0.0) << "merge methods must be bitwise equal";
        else EXPECT_LE(d, 1e-5);
      }
     }
    }
  }
}

// The strip shares: with no fixed time, half-way to the speed shares; a rank that starts later
// (or plans longer) gets less, so that at the target every rank ends its strip at once.
TEST(Engine, NextStripSharesEqualTheRanksEnds) {
  const double cost = 1000;
  std::vector<double> s = next_strip_shares({0.5, 0.5}, {300, 100}, {0, 0}, cost);
  EXPECT_NEAR(s[0], 0.5 * 0.5 + 0.5 * 0.75, 1e-12);
  EXPECT_NEAR(s[0] + s[1], 1.0, 1e-12);
  // Equal speeds, rank 1 0.5 ms late: the target ends at T = (1000 + 100 * 0.5) / 200 = 5.25 ms,
  // rank 0 with 525, rank 1 with 475 of the cost; repeated, the shares converge there.
  std::vector<double> t = {0.5, 0.5};
  for (int n = 0; n < 40; ++n) t = next_strip_shares(t, {100, 100}, {0, 0.5}, cost);
  EXPECT_NEAR(t[0], 0.525, 1e-9);
  EXPECT_NEAR(t[1], 0.475, 1e-9);
  EXPECT_NEAR(0 + t[0] * cost / 100, 0.5 + t[1] * cost / 100, 1e-6);  // the ends meet
  // A rank whose fixed time exceeds the others' whole frame keeps the least share.
  std::vector<double> u = {0.25, 0.25, 0.25, 0.25};
  for (int n = 0; n < 40; ++n) u = next_strip_shares(u, {100, 100, 100, 100}, {0, 0, 0, 50}, cost);
  EXPECT_NEAR(u[0] + u[1] + u[2] + u[3], 1.0, 1e-12);
  EXPECT_LT(u[3], 0.02);  // the floor, 0.05 / P, renormalized
  EXPECT_NEAR(u[0], u[2], 1e-12);
  EXPECT_NEAR(u[0], (1 - u[3]) / 3, 1e-9);
}

// Replicated, the balanced strips are cut across v (each rank composites whole rows of its
// strip) even where the larger shear is along u, the paper's cut axis, which the distributed
// residency takes on an axis's first frame (and keeps while it holds that axis's stores); the
// pixels are the serial renderer's bit for bit either way.
TEST(Engine, ReplicatedBalancedStripsAreCutAcrossV) {
  Volume vol = test::make_blobs(29, 23, 19, {1, 1.2, 1.5});
  vol.value_range = {0, 255};
  const std::string dir = write_phantom(vol, "cutv");
  Renderer serial(std::make_shared<Volume>(load_volume(dir + "/cutv.json")));
  TransferFunction tf = test::ramp_tf(true, true);
  serial.set_transfer_function(tf);
  const std::vector<std::array<double, 2>> views = {{20, 10}, {35, 5}, {60, 15}, {110, 20}, {250, -30}};
  std::vector<json> reqs;
  for (const auto& v : views)
    reqs.push_back({{"v", 1}, {"type", "render"}, {"dataset", "cutv"}, {"view", {{"azimuth", v[0]}, {"elevation", v[1]}}},
                    {"width", 40}, {"height", 36}, {"transfer_function", tf_json(tf)}, {"method", "1d-balanced"},
                    {"format", "float"}});
  for (int P : {2, 3}) {
    std::vector<Frame> rep = run_engine(P, dir, reqs, {Residency::replicated});
    std::vector<Frame> dis;  // each view on an engine of its own: a held axis keeps the cut its stores have
    for (const json& req : reqs) dis.push_back(run_engine(P, dir, {req}, {Residency::distributed}).front());
    int cut_u = 0;  // views on which the distributed residency (the larger shear) cuts across u
    for (size_t n = 0; n < views.size(); ++n) {
      SCOPED_TRACE("P=" + std::to_string(P) + " az=" + std::to_string(views[n][0]));
      ASSERT_TRUE(rep[n].header["ok"].get<bool>()) << rep[n].header.dump();
      ASSERT_TRUE(dis[n].header["ok"].get<bool>()) << dis[n].header.dump();
      EXPECT_EQ(rep[n].header["partition"]["cut_axis"], "v");
      cut_u += dis[n].header["partition"]["cut_axis"] == "u";
      View v = test_view(views[n]);
      const std::vector<unsigned char> want = encode_image(serial.render(v, RenderOptions{}), ImageFormat::raw_float);
      EXPECT_EQ(max_diff(rep[n].payload, want), 0.0);
      EXPECT_EQ(max_diff(dis[n].payload, want), 0.0);
    }
    EXPECT_GE(cut_u, 2) << "the views must include some whose larger shear is along u";
  }
}

// A user dragging: 1-degree steps across the 45-degree principal-axis switch,
// then transfer-function edits on the way, in both residencies. Every frame
// equals the serial renderer's bit for bit (merge method).
TEST(Engine, OneDegreeOrbitAcrossAnAxisSwitchAndTransferFunctionEditsEqualSerial) {
  Volume vol = test::make_blobs(31, 27, 17, {1, 1, 2});
  vol.value_range = {0, 255};
  const std::string dir = write_phantom(vol, "drag");
  Volume loaded = load_volume(dir + "/drag.json");
  Renderer serial(std::make_shared<Volume>(loaded));
  std::vector<TransferFunction> tfs = {test::ramp_tf(true, true), test::ramp_tf(false, false),
                                       test::ramp_tf(true, false)};
  std::vector<json> reqs;
  std::vector<std::pair<double, size_t>> views;  // azimuth, transfer function
  // The spacing makes the z-to-x switch fall at atan(1/2) = 26.6 degrees.
  for (int a = 20; a <= 34; ++a) views.push_back({double(a), size_t((a - 20) / 5)});
  for (const auto& [az, t] : views)
    reqs.push_back({{"v", 1}, {"type", "render"}, {"dataset", "drag"}, {"view", {{"azimuth", az}, {"elevation", 12}}},
                    {"width", 48}, {"height", 40}, {"transfer_function", tf_json(tfs[t])}, {"method", "1d-balanced"},
                    {"quality", {{"ert", 0.95}}}, {"format", "float"}});
  for (int P : {1, 2, 3, 4, 7, 8}) {
    for (const RunOptions& mode : kResidencies) {
      std::vector<Frame> frames = run_engine(P, dir, reqs, mode);
      for (size_t n = 0; n < reqs.size(); ++n) {
        SCOPED_TRACE("P=" + std::to_string(P) + " " + label(mode) + " az=" + std::to_string(views[n].first));
        ASSERT_TRUE(frames[n].header["ok"].get<bool>()) << frames[n].header.dump();
        EXPECT_EQ(frames[n].header["residency"], residency_name(mode.residency));
        serial.set_transfer_function(tfs[views[n].second]);
        View v;
        v.azimuth = views[n].first;
        v.elevation = 12;
        v.width = 48;
        v.height = 40;
        RenderOptions ro;
        ro.ert_threshold = 0.95f;
        EXPECT_EQ(max_diff(frames[n].payload, encode_image(serial.render(v, ro), ImageFormat::raw_float)), 0.0);
        if (mode.residency == Residency::replicated) {
          EXPECT_EQ(frames[n].header["bytes_moved"].get<int64_t>(), 0);
        }
      }
      EXPECT_NE(frames.front().header["partition"]["principal_axis"], frames.back().header["partition"]["principal_axis"])
          << "the orbit must cross a principal-axis switch";
    }
  }
}

// A view that does not move keeps its per-view tables (render_module()) and its cost tables
// (partition/column_cost.h) from frame to frame: they must follow every transfer-function,
// shading and blend change at that same view. Each frame equals the serial renderer's (merge
// method: bit for bit), at P = 1, 2, 3, 4, 7, 8, in both residencies.
TEST(Engine, AViewThatDoesNotMoveFollowsTransferFunctionAndBlendChanges) {
  Volume vol = test::make_blobs(27, 23, 19, {1, 1.1, 1.4});
  vol.value_range = {0, 255};
  const std::string dir = write_phantom(vol, "still");
  Renderer serial(std::make_shared<Volume>(load_volume(dir + "/still.json")));
  const std::vector<TransferFunction> tfs = {test::ramp_tf(true, true), test::ramp_tf(true, false),
                                             test::step_tf(90, 0.8)};
  // (transfer function, blend): repeats, changes and returns, all at one view.
  const std::vector<std::pair<size_t, std::string>> steps = {{0, "composite"}, {0, "composite"}, {1, "composite"},
                                                             {0, "composite"}, {0, "mip"},       {0, "composite"},
                                                             {2, "composite"}, {2, "composite"}, {0, "composite"}};
  std::vector<json> reqs;
  for (const auto& [t, m] : steps)
    reqs.push_back({{"v", 1}, {"type", "render"}, {"dataset", "still"}, {"blend", m},
                    {"view", {{"azimuth", 33}, {"elevation", 21}}}, {"width", 40}, {"height", 36},
                    {"transfer_function", tf_json(tfs[t])}, {"method", "1d-balanced"}, {"format", "float"}});
  for (int P : {1, 2, 3, 4, 7, 8}) {
    for (const RunOptions& mode : kResidencies) {
      const std::vector<Frame> frames = run_engine(P, dir, reqs, mode);
      for (size_t n = 0; n < reqs.size(); ++n) {
        SCOPED_TRACE("P=" + std::to_string(P) + " " + label(mode) + " step " + std::to_string(n));
        ASSERT_TRUE(frames[n].header["ok"].get<bool>()) << frames[n].header.dump();
        serial.set_transfer_function(tfs[steps[n].first]);
        RenderOptions o;
        o.blend = blend_mode_from_name(steps[n].second);
        EXPECT_EQ(max_diff(frames[n].payload, encode_image(serial.render(test_view({33, 21}), o),
                                                           ImageFormat::raw_float)), 0.0);
      }
      EXPECT_NE(frames[0].payload, frames[2].payload) << "the transfer functions must change the image";
      EXPECT_NE(frames[3].payload, frames[4].payload) << "the blend mode must change the image";
    }
  }
}

// A merge frame's per-rank figures reach rank 0 with each rank's pixels (no gather of their
// own): every entry is its rank's, with its module's voxels, its times and what it sent.
// ranks[].page_faults: each rank's main thread's minor faults in the frame. A data set's first frame
// touches new memory on every rank (its slab, classes, normals and encodings); the same view again touches
// what the first frame left (the buffers are kept per data set), so it faults far less. Each test runs in a
// process of its own (gtest_discover_tests), so the first frame's memory cannot come from an earlier test.
TEST(Engine, PageFaultsCountEachRanksFirstTouchOfNewMemory) {
  Volume vol = test::make_blobs(96, 80, 64, {1, 1, 1});
  vol.value_range = {0, 255};
  const std::string dir = write_phantom(vol, "faults");
  for (const RunOptions& mode : kResidencies) {
    SCOPED_TRACE(label(mode));
    std::vector<json> reqs;
    for (int n = 0; n < 3; ++n)
      reqs.push_back({{"v", 1}, {"type", "render"}, {"dataset", "faults"},
                      {"view", {{"azimuth", 30}, {"elevation", 15}}}, {"width", 64}, {"height", 64},
                      {"transfer_function", tf_json(test::ramp_tf(true, true))}, {"method", "1d"},
                      {"format", "raw"}});
    const std::vector<Frame> frames = run_engine(2, dir, reqs, mode);
    for (const Frame& fr : frames) ASSERT_TRUE(fr.header["ok"].get<bool>()) << fr.header.dump();
    for (int q = 0; q < 2; ++q) {
      const int64_t first = frames[0].header["ranks"][q]["page_faults"].get<int64_t>();
      const int64_t again = frames[2].header["ranks"][q]["page_faults"].get<int64_t>();
      // The first frame: at least the rank's classes and normals (2 x 2 bytes a voxel of its half) in 4 KiB pages.
      EXPECT_GT(first, int64_t(96 * 80 * 64 / 2 * 4 / 4096) / 2) << "rank " << q;
      EXPECT_LT(again * 10, first) << "rank " << q << ": the third frame of the same view faults a tenth as often";
    }
  }
}

TEST(Engine, EveryRanksFiguresReachTheReplyWithItsPixels) {
  Volume vol = test::make_blobs(29, 23, 19, {1, 1.2, 1.5});
  vol.value_range = {0, 255};
  const std::string dir = write_phantom(vol, "figures");
  for (const char* format : {"raw", "float"})
    for (int P : {2, 3, 4}) {
      std::vector<json> reqs;
      for (int n = 0; n < 3; ++n)
        reqs.push_back({{"v", 1}, {"type", "render"}, {"dataset", "figures"},
                        {"view", {{"azimuth", 30 + n}, {"elevation", 15}}}, {"width", 40}, {"height", 36},
                        {"transfer_function", tf_json(test::ramp_tf(true, true))}, {"method", "1d-balanced"},
                        {"format", format}});
      const std::vector<Frame> frames = run_engine(P, dir, reqs, {Residency::replicated});
      for (const Frame& fr : frames) {
        SCOPED_TRACE(std::string(format) + " P=" + std::to_string(P));
        ASSERT_TRUE(fr.header["ok"].get<bool>()) << fr.header.dump();
        const json& ranks = fr.header["ranks"];
        ASSERT_EQ(ranks.size(), size_t(P));
        int64_t voxels = 0, sent_by_others = 0;
        for (int q = 0; q < P; ++q) {
          EXPECT_EQ(ranks[q]["rank"].get<int>(), q);
          EXPECT_GT(ranks[q]["render_ms"].get<double>(), 0.0) << "rank " << q;
          EXPECT_GT(ranks[q]["resident_bytes"].get<int64_t>(), 0) << "rank " << q;
          EXPECT_FALSE(ranks[q]["axes_ready"].get<std::string>().empty()) << "rank " << q;
          EXPECT_EQ(ranks[q]["axes_ready"], ranks[0]["axes_ready"]) << "every rank encodes the same axes";
          voxels += ranks[q]["voxels"].get<int64_t>();
          if (q > 0) sent_by_others += ranks[q]["bytes_sent"].get<int64_t>();
        }
        EXPECT_GT(sent_by_others, 0) << "the other ranks' pixels";
        EXPECT_EQ(voxels, int64_t(29) * 23 * 19) << "the modules tile the volume";
      }
    }
}

// Replicated, P > 1: after a classification's first frame the other two axes are encoded a part
// a frame; a frame that turns to another (ready) axis does no part, and the part goes to the next
// frame: the last axis is whole one frame later than when the view stays, and the pixels are those
// of the serial renderer throughout.
TEST(Engine, AFrameThatTurnsToAnotherAxisEncodesNoPart) {
  Volume vol = test::make_blobs(45, 39, 33, {1, 1.2, 1.5});
  vol.value_range = {0, 255};
  const std::string dir = write_phantom(vol, "turn");
  Renderer serial(std::make_shared<Volume>(load_volume(dir + "/turn.json")));
  const TransferFunction tf = test::ramp_tf(true, true);
  serial.set_transfer_function(tf);
  auto request = [&](std::array<double, 2> az_el) {
    return json{{"v", 1},        {"type", "render"},
                {"dataset", "turn"}, {"view", {{"azimuth", az_el[0]}, {"elevation", az_el[1]}}},
                {"width", 40},   {"height", 36},
                {"transfer_function", tf_json(tf)}, {"method", "1d-balanced"}, {"format", "float"}};
  };
  auto ready = [](const Frame& fr) { return fr.header["ranks"][0]["axes_ready"].get<std::string>(); };
  auto encoded_ms = [](const Frame& fr, int q) { return fr.header["ranks"][q]["encode_rle_ms"].get<double>(); };
  const std::array<double, 2> stay = {0, 15};  // along z, leaning to y: y is encoded first, then x
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    const std::vector<json> still(80, request(stay));
    const std::vector<Frame> a = run_engine(P, dir, still, {Residency::replicated});
    size_t first = 0, all = 0;  // frames at which two, then three axes are whole
    for (size_t n = 0; n < a.size(); ++n) {
      ASSERT_TRUE(a[n].header["ok"].get<bool>()) << a[n].header.dump();
      if (!first && ready(a[n]).size() == 2) first = n;
      if (!all && ready(a[n]).size() == 3) all = n;
    }
    ASSERT_GT(first, 0u);
    ASSERT_GT(all, first + 1) << "the last axis needs more than one part";
    const std::string done = ready(a[first]);
    ASSERT_NE(done.find('y'), std::string::npos) << "y ahead of x for a view leaning to y: " << done;
    // Turn to y (looking down) right after y is whole, and stay there.
    const std::array<double, 2> down = {0, 75};
    std::vector<json> turning = still;
    for (size_t n = first + 1; n < turning.size(); ++n) turning[n] = request(down);
    const std::vector<Frame> b = run_engine(P, dir, turning, {Residency::replicated});
    const Frame& turn = b[first + 1];
    ASSERT_TRUE(turn.header["ok"].get<bool>()) << turn.header.dump();
    EXPECT_EQ(turn.header["partition"]["principal_axis"], "y");
    for (int q = 0; q < P; ++q) {
      EXPECT_EQ(encoded_ms(turn, q), 0.0) << "rank " << q << ": a part on the frame that turned";
      EXPECT_GT(encoded_ms(b[first + 2], q), 0.0) << "rank " << q << ": the part, one frame on";
    }
    EXPECT_EQ(ready(b[all]).size(), 2u) << "the last axis one part behind";
    EXPECT_EQ(ready(b[all + 1]).size(), 3u);
    for (size_t n = first; n < first + 4; ++n) {
      const Image want = serial.render(test_view(n <= first ? stay : down), RenderOptions{});
      EXPECT_EQ(max_diff(b[n].payload, encode_image(want, ImageFormat::raw_float)), 0.0) << "frame " << n;
    }
  }
}

// A reply's straight-alpha RGBA8 pixels: raw as sent, PNG and WebP decoded (w x h checked).
std::vector<uint8_t> decode_rgba8(const std::vector<unsigned char>& payload, ImageFormat f, int w, int h) {
  if (f == ImageFormat::raw_rgba8) return {payload.begin(), payload.end()};
  int dw = 0, dh = 0;
  std::vector<uint8_t> out;
  if (f == ImageFormat::webp) {
    if (uint8_t* p = WebPDecodeRGBA(payload.data(), payload.size(), &dw, &dh)) {
      out.assign(p, p + size_t(dw) * dh * 4);
      WebPFree(p);
    }
  } else {
    spng_ctx* ctx = spng_ctx_new(0);
    spng_ihdr ihdr{};
    size_t size = 0;
    if (spng_set_png_buffer(ctx, payload.data(), payload.size()) == 0 && spng_get_ihdr(ctx, &ihdr) == 0 &&
        spng_decoded_image_size(ctx, SPNG_FMT_RGBA8, &size) == 0) {
      out.resize(size);
      if (spng_decode_image(ctx, out.data(), out.size(), SPNG_FMT_RGBA8, 0) != 0) out.clear();
      dw = int(ihdr.width), dh = int(ihdr.height);
    }
    spng_ctx_free(ctx);
  }
  EXPECT_EQ(dw, w);
  EXPECT_EQ(dh, h);
  return out;
}

// 8-bit replies are assembled from pixels each rank converted itself (background
// included): the bytes equal the serial renderer's encoding, whatever the method.
TEST(Engine, EightBitRepliesEqualSerialEncodingWithAndWithoutBackground) {
  Volume vol = test::make_blobs(27, 23, 19, {1, 1.2, 1.5});
  vol.value_range = {0, 255};
  const std::string dir = write_phantom(vol, "bytes");
  Volume loaded = load_volume(dir + "/bytes.json");
  TransferFunction tf = test::ramp_tf(true, true);
  Renderer serial(std::make_shared<Volume>(loaded));
  serial.set_transfer_function(tf);
  std::map<std::string, int> checked;  // frames compared with serial, per format
  double worst_webp = 99;              // lowest WebP PSNR over black (non-merge methods)
  for (const char* format : {"raw", "png", "webp"}) {
    for (const bool bg : {false, true}) {
      for (const std::string method : {"1d-balanced", "sheared", "2d", "slice", "volume"}) {
        std::vector<json> reqs;
        for (double az : {15.0, 70.0})
          reqs.push_back({{"v", 1}, {"type", "render"}, {"dataset", "bytes"}, {"view", {{"azimuth", az}, {"elevation", 20}}},
                          {"width", 45}, {"height", 38}, {"transfer_function", tf_json(tf)}, {"method", method},
                          {"format", format}, {"background", bg ? json{0.2, 0.4, 0.9} : json(nullptr)}});
        for (int P : {1, 2, 3, 4}) {
          std::vector<Frame> frames = run_engine(P, dir, reqs);
          for (size_t n = 0; n < reqs.size(); ++n) {
            SCOPED_TRACE(std::string(format) + (bg ? " over a background " : " transparent ") + method +
                         " P=" + std::to_string(P) + " view " + std::to_string(n));
            ASSERT_TRUE(frames[n].header["ok"].get<bool>()) << frames[n].header.dump();
            View v;
            v.azimuth = reqs[n]["view"]["azimuth"].get<double>();
            v.elevation = 20;
            v.width = 45;
            v.height = 38;
            RenderOptions ro;
            if (bg) ro.background = Vec3{0.2, 0.4, 0.9};
            const ImageFormat f = std::string(format) == "raw" ? ImageFormat::raw_rgba8
                                  : std::string(format) == "png" ? ImageFormat::png : ImageFormat::webp;
            const bool merge = method == "1d-balanced" || method == "sheared";
            const Image serial_image = serial.render(v, ro);
            // Merge methods are bitwise serial in every format. For the others the decoded 8-bit pixels
            // are within one step of serial's (raw, PNG: lossless); lossy WebP's alpha within one step
            // and its colour over black within a PSNR bound of serial's.
            if (merge) {
              EXPECT_EQ(frames[n].payload, encode_image(serial_image, f));
              ++checked[format];
              continue;
            }
            const std::vector<uint8_t> want = encode_image(serial_image, ImageFormat::raw_rgba8);
            const std::vector<uint8_t> got = decode_rgba8(frames[n].payload, f, 45, 38);
            ASSERT_EQ(got.size(), want.size());
            double se = 0;
            for (size_t b = 0; b < want.size(); ++b) {
              if (f != ImageFormat::webp || b % 4 == 3) {
                ASSERT_LE(std::abs(int(got[b]) - int(want[b])), 1) << "byte " << b;
              } else {
                const double d = (double(got[b]) * got[b | 3] - double(want[b]) * want[b | 3]) / 255;
                se += d * d;
              }
            }
            if (f == ImageFormat::webp) {
              const double psnr = se == 0 ? 99 : 10 * std::log10(255.0 * 255 / (se / (want.size() / 4 * 3)));
              EXPECT_GE(psnr, 32.0);  // measured 37.2 dB at worst
              worst_webp = std::min(worst_webp, psnr);
            }
            ++checked[format];
          }
        }
      }
    }
  }
  // 2 backgrounds x 5 methods x 4 rank counts x 2 views, every one compared in every format.
  EXPECT_EQ(checked, (std::map<std::string, int>{{"raw", 80}, {"png", 80}, {"webp", 80}}));
  std::printf("worst non-merge WebP PSNR over black against serial: %.1f dB\n", worst_webp);
}

TEST(Engine, ReplicatedResidencyMovesNoVoxelsAndReportsResidentBytes) {
  Volume vol = test::make_blobs(24, 20, 16);
  const std::string dir = write_phantom(vol, "rep");
  json base = {{"v", 1}, {"type", "render"}, {"dataset", "rep"}, {"view", {{"azimuth", 10}}}, {"width", 32},
               {"height", 32}, {"transfer_function", "linear-grey"}, {"method", "1d"}, {"format", "raw"}};
  json turned = base;
  turned["view"]["azimuth"] = 100;  // principal axis x
  std::vector<Frame> f = run_engine(3, dir, {base, turned, base}, {Residency::automatic});
  for (const Frame& x : f) {
    ASSERT_TRUE(x.header["ok"].get<bool>()) << x.header.dump();
    EXPECT_EQ(x.header["residency"], "replicated") << "a small data set under a large limit is replicated";
    EXPECT_FALSE(x.header["repartitioned"].get<bool>());
    EXPECT_EQ(x.header["bytes_moved"].get<int64_t>(), 0);
    ASSERT_EQ(x.header["ranks"].size(), 3u) << x.header.dump();
    for (const json& r : x.header["ranks"]) EXPECT_GE(r["resident_bytes"].get<int64_t>(), int64_t(3 * 24 * 20 * 16 * 4));
  }
  EXPECT_EQ(f[2].payload, f[0].payload);
}

TEST(Engine, ResidentBytesCountTheCutsProjectionsAndTables) {
  Volume vol = test::make_blobs(24, 20, 16);
  const std::string dir = write_phantom(vol, "plan");
  json base = {{"v", 1}, {"type", "render"}, {"dataset", "plan"}, {"view", {{"azimuth", 10}}}, {"width", 32},
               {"height", 32}, {"transfer_function", "linear-grey"}, {"method", "1d-balanced"}, {"format", "raw"}};
  json turned = base;
  turned["view"]["azimuth"] = 100;  // principal axis x
  std::vector<Frame> f = run_engine(3, dir, {base, base, turned, turned, base}, {Residency::automatic});
  // The balanced cuts keep projections of the non-transparent voxels (int64 counts: at least 20 x 16 +
  // 24 x 16 + 24 x 20 of them for the whole volume) and cut tables: resident, beside the replica's voxels.
  const int64_t projections = int64_t(sizeof(int64_t)) * (20 * 16 + 24 * 16 + 24 * 20);
  for (const Frame& x : f) {
    ASSERT_TRUE(x.header["ok"].get<bool>()) << x.header.dump();
    for (const json& r : x.header["ranks"]) {
      EXPECT_GE(r["planning_bytes"].get<int64_t>(), projections) << r.dump();
      EXPECT_GE(r["resident_bytes"].get<int64_t>(), int64_t(3 * 24 * 20 * 16 * 4) + r["planning_bytes"].get<int64_t>());
    }
  }
  // Turned to x, each rank holds x's projections and cut table as well: more than on the first frame.
  for (size_t q = 0; q < 3; ++q)
    EXPECT_GT(f[4].header["ranks"][q]["planning_bytes"].get<int64_t>(), f[0].header["ranks"][q]["planning_bytes"].get<int64_t>())
        << "rank " << q;
}

TEST(Engine, ResidencyFollowsTheMemoryLimitAndTooLargeIsAClearError) {
  const std::string dir = write_phantom(test::make_blobs(20, 18, 16), "budget");
  json render = {{"v", 1}, {"type", "render"}, {"dataset", "budget"}, {"width", 16}, {"height", 16}, {"format", "raw"}};
  // A replica takes 3 orders x 4 bytes x 5760 voxels (plus as much for encodings); the largest slab
  // 9 x 360 voxels x 12 bytes (classes, normals and two axis orders).
  // (The limit also holds the 16 x 16 frame's buffers: frame_buffer_estimate, about 120 KB; a replica would need 177 KB.)
  std::vector<Frame> f = run_engine(2, dir, {render}, {Residency::automatic, 175000});
  ASSERT_TRUE(f[0].header["ok"].get<bool>()) << f[0].header.dump();
  EXPECT_EQ(f[0].header["residency"], "distributed") << "a budget below a replica keeps each rank to its share";
  f = run_engine(2, dir, {render, render}, {Residency::automatic, 1000});
  ASSERT_FALSE(f[0].header["ok"].get<bool>());
  EXPECT_EQ(f[0].header["error"]["code"], "bad_dataset");
  EXPECT_EQ(f[0].header["error"]["field"], "dataset");
  EXPECT_NE(f[0].header["error"]["message"].get<std::string>().find("memory limit"), std::string::npos)
      << f[0].header["error"]["message"];
  EXPECT_FALSE(f[1].header["ok"].get<bool>()) << "the engine keeps serving, and refuses again";
}

TEST(Engine, SameCaseMovesNothingAndErrorsKeepServing) {
  Volume vol = test::make_blobs(24, 20, 16);
  const std::string dir = write_phantom(vol, "small");
  json base = {{"v", 1}, {"type", "render"}, {"dataset", "small"}, {"view", {{"azimuth", 10}}}, {"width", 32},
               {"height", 32}, {"transfer_function", "linear-grey"}, {"method", "1d"}, {"format", "raw"}};
  json again = base;
  json turned = base;
  turned["view"]["azimuth"] = 100;  // principal axis x: repartition
  json bad = base;
  bad["dataset"] = "missing";
  std::vector<Frame> f = run_engine(3, dir, {base, again, bad, turned, base}, {Residency::distributed});
  EXPECT_TRUE(f[0].header["repartitioned"].get<bool>());
  EXPECT_GT(f[0].header["bytes_moved"].get<int64_t>(), 0);
  EXPECT_FALSE(f[1].header["repartitioned"].get<bool>()) << "same view, same case: nothing may move";
  EXPECT_EQ(f[1].header["bytes_moved"].get<int64_t>(), 0);
  EXPECT_EQ(f[0].payload, f[1].payload);
  EXPECT_FALSE(f[2].header["ok"].get<bool>());
  EXPECT_EQ(f[2].header["error"]["code"], "not_found");
  EXPECT_EQ(f[2].header["error"]["field"], "dataset");
  EXPECT_TRUE(f[3].header["ok"].get<bool>());
  EXPECT_TRUE(f[3].header["repartitioned"].get<bool>());
  EXPECT_EQ(f[3].header["partition"]["principal_axis"], "x");
  EXPECT_EQ(f[4].payload, f[0].payload) << "back to the first view after an axis change";
}

// The turn tests' phantom (1:1:2 voxels, modules large beside a frame's buffers) written as `name`, and a
// 48x40 1d-balanced render of it at an azimuth (the spacing puts the z-to-x switch at 26.6 degrees).
std::string write_turn_phantom(const std::string& name) {
  Volume vol = test::make_blobs(96, 88, 96, {1, 1, 2});
  vol.value_range = {0, 255};
  return write_phantom(vol, name);
}
json turn_view(const std::string& name, double azimuth, const std::string& method = "1d-balanced") {
  return json{{"v", 1}, {"type", "render"}, {"dataset", name}, {"view", {{"azimuth", azimuth}, {"elevation", 12}}},
              {"width", 48}, {"height", 40}, {"transfer_function", tf_json(test::ramp_tf(true, true))},
              {"method", method}, {"quality", {{"ert", 0.95}}}, {"format", "float"}};
}

// The distributed residency keeps each principal axis's modules while the memory limit holds them:
// a turn back to an axis moves and encodes nothing, and gives the same pixels. Under a limit that
// holds one axis's modules only, the turn back moves them again and no rank goes over the limit.
TEST(Engine, ATurnBackToAnAxisMovesNothingWhileTheMemoryLimitHoldsItsModules) {
  const std::string dir = write_turn_phantom("turn");
  const std::array<int, 3> dims{96, 88, 96};
  auto view = [](double azimuth) { return turn_view("turn", azimuth); };
  const std::vector<json> reqs = {view(20), view(34), view(20), view(34), json{{"v", 1}, {"type", "status"}}};
  auto largest_resident = [](const Frame& fr) {
    int64_t m = 0;
    for (const json& rank : fr.header["ranks"]) m = std::max(m, rank["resident_bytes"].get<int64_t>());
    return m;
  };
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    std::vector<Frame> f = run_engine(P, dir, reqs, {Residency::distributed});
    for (const Frame& fr : f) ASSERT_TRUE(fr.header["ok"].get<bool>()) << fr.header.dump();
    ASSERT_EQ(f[4].header["datasets"].size(), 1u);
    ASSERT_EQ(f[0].header["partition"]["principal_axis"], "z");
    ASSERT_EQ(f[1].header["partition"]["principal_axis"], "x");
    EXPECT_GT(f[1].header["bytes_moved"].get<int64_t>(), 0) << "the first turn to x moves its modules";
    for (size_t n : {size_t(2), size_t(3)}) {
      EXPECT_FALSE(f[n].header["repartitioned"].get<bool>()) << "frame " << n << ": " << f[n].header.dump();
      EXPECT_EQ(f[n].header["bytes_moved"].get<int64_t>(), 0) << "frame " << n;
      for (const json& rank : f[n].header["ranks"]) EXPECT_EQ(rank["encode_rle_ms"].get<double>(), 0.0) << "frame " << n;
      EXPECT_EQ(max_diff(f[n].payload, f[n - 2].payload), 0.0) << "frame " << n << " against the same view before";
    }
    const int64_t one_axis = largest_resident(f[0]), two_axes = largest_resident(f[1]);
    EXPECT_GT(two_axes, one_axis) << "both axes' modules held";
    // A limit between one axis's modules and two: the other axis's are dropped after each turn. The engine
    // counts a frame's buffers as at least its estimate (admit_buffers()); the status reports those held.
    const int64_t estimate = int64_t(frame_buffer_estimate(48, 40, ImageFormat::raw_float, dims, P));
    const int64_t buffers = f[4].header["datasets"][0]["buffer_bytes"].get<int64_t>();
    const int64_t limit = one_axis + estimate + (two_axes - one_axis) / 2;
    ASSERT_GT((two_axes - one_axis) / 2, std::min(estimate, buffers)) << "the modules must weigh more than the buffers";
    std::vector<Frame> tight = run_engine(P, dir, reqs, {Residency::distributed, size_t(limit)});
    for (size_t n = 0; n < 4; ++n) {
      ASSERT_TRUE(tight[n].header["ok"].get<bool>()) << tight[n].header.dump();
      EXPECT_LE(largest_resident(tight[n]), limit) << "frame " << n;
      EXPECT_EQ(max_diff(tight[n].payload, f[n].payload), 0.0) << "frame " << n << ": the same pixels as with room";
      if (n > 0) {
        EXPECT_GT(tight[n].header["bytes_moved"].get<int64_t>(), 0) << "frame " << n << ": moved again";
      }
    }
    // A limit that holds both axes' modules beside the small frames but not beside a large frame's buffers:
    // the large frame is admitted once the other axis's modules give way (not refused as too large).
    json large = view(34);
    large["width"] = 400;
    large["height"] = 400;
    const int64_t large_estimate = int64_t(frame_buffer_estimate(400, 400, ImageFormat::raw_float, dims, P));
    int64_t planning = 0;
    for (const json& rank : f[1].header["ranks"]) planning = std::max(planning, rank["planning_bytes"].get<int64_t>());
    const int64_t roomy = two_axes + large_estimate - (two_axes - one_axis) / 2;
    ASSERT_GT((two_axes - one_axis) / 2, buffers + planning) << "the modules must weigh more than the buffers";
    std::vector<Frame> g = run_engine(P, dir, {view(20), view(34), view(20), large}, {Residency::distributed, size_t(roomy)});
    for (const Frame& fr : g) ASSERT_TRUE(fr.header["ok"].get<bool>()) << fr.header.dump();
    EXPECT_EQ(g[2].header["bytes_moved"].get<int64_t>(), 0) << "both axes held beside the small frames";
    EXPECT_GT(g[3].header["bytes_moved"].get<int64_t>(), 0) << "x's modules gave way to the large frame's buffers";
  }
}

// Distributed, a view that keeps turning: the modules of the axis it turns to next move and encode a part a
// frame before the turn (Engine::place_modules_ahead), so the frame that turns moves and encodes nothing,
// and every frame's pixels are those of the engine that moves them at the turn. Under a limit that cannot
// hold both axes' modules nothing moves ahead, and the turn moves them.
//
// Method 1d: its cuts follow the view alone. 1d-balanced's follow the ranks' measured times too, and on a loaded
// host (ctest -j2 beside other work) two frames in a row a third apart in time are an urgent imbalance whose new
// cuts move voxels between turns (Engine::rebalance_strips): a moves count that depended on the host.
TEST(Engine, ATurnForeseenFindsTheNextAxisModulesInPlace) {
  const std::string dir = write_turn_phantom("ahead");
  const std::array<int, 3> dims{96, 88, 96};
  auto view = [](double azimuth) { return turn_view("ahead", azimuth, "1d"); };
  std::vector<json> orbit;
  for (int az = 6; az <= 32; ++az) orbit.push_back(view(az));  // 1 degree a frame: x from 27 on
  const size_t turn = 27 - 6;
  for (int P : {1, 2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    const std::vector<Frame> ahead = run_engine(P, dir, orbit, {Residency::distributed});
    const std::vector<Frame> at_turn = run_engine(P, dir, orbit, {Residency::distributed, size_t(1) << 33, false});
    int64_t moved_before = 0;
    for (size_t n = 0; n < orbit.size(); ++n) {
      ASSERT_TRUE(ahead[n].header["ok"].get<bool>()) << ahead[n].header.dump();
      ASSERT_TRUE(at_turn[n].header["ok"].get<bool>()) << at_turn[n].header.dump();
      EXPECT_EQ(ahead[n].header["partition"]["principal_axis"], n < turn ? "z" : "x") << "frame " << n;
      EXPECT_EQ(max_diff(ahead[n].payload, at_turn[n].payload), 0.0) << "frame " << n << ": the same pixels";
      if (n > 0 && n < turn) moved_before += ahead[n].header["bytes_moved"].get<int64_t>();
    }
    EXPECT_GT(at_turn[turn].header["bytes_moved"].get<int64_t>() + (P == 1 ? 1 : 0), 0) << "moved at the turn";
    EXPECT_TRUE(at_turn[turn].header["repartitioned"].get<bool>());
    if (P > 1) { EXPECT_GT(moved_before, 0) << "x's modules move before the turn"; }
    EXPECT_FALSE(ahead[turn].header["repartitioned"].get<bool>()) << ahead[turn].header.dump();
    EXPECT_EQ(ahead[turn].header["bytes_moved"].get<int64_t>(), 0);
    for (const json& rank : ahead[turn].header["ranks"])
      EXPECT_EQ(rank["encode_rle_ms"].get<double>(), 0.0) << "the turn encodes nothing: " << rank.dump();
    // A limit that holds z's modules (within their margin: what they grow by with room is not needed) and the
    // frame beside them, but not x's as well: nothing moves ahead.
    const std::vector<Frame> within_margin =
        run_engine(P, dir, orbit, {Residency::distributed, size_t(1) << 33, false, false});
    int64_t one_axis = 0, with_ahead = 0;
    for (size_t n = 0; n < turn; ++n)
      for (const json& rank : within_margin[n].header["ranks"])
        one_axis = std::max(one_axis, rank["resident_bytes"].get<int64_t>());
    for (const json& rank : ahead[turn - 1].header["ranks"]) with_ahead = std::max(with_ahead, rank["resident_bytes"].get<int64_t>());
    const int64_t estimate = int64_t(frame_buffer_estimate(48, 40, ImageFormat::raw_float, dims, P));
    ASSERT_GT(with_ahead, one_axis) << "x's modules held beside z's";
    const std::vector<Frame> tight = run_engine(P, dir, orbit, {Residency::distributed, size_t(one_axis + estimate)});
    for (size_t n = 0; n < orbit.size(); ++n) {
      ASSERT_TRUE(tight[n].header["ok"].get<bool>()) << tight[n].header.dump();
      EXPECT_EQ(max_diff(tight[n].payload, at_turn[n].payload), 0.0) << "frame " << n;
      if (!tight[n].header["repartitioned"].get<bool>()) {  // only the modules in use move, when they do
        EXPECT_EQ(tight[n].header["bytes_moved"].get<int64_t>(), 0) << "frame " << n;
      }
    }
    EXPECT_TRUE(tight[turn].header["repartitioned"].get<bool>()) << "the turn moves them";
  }
}

// Distributed, a budget with room: the stores keep what they held (EngineSettings::grow_stores), so an
// orbit's second pass moves nothing and gives the pixels of stores kept within their margin. A budget
// without that room keeps them within the margin: the second pass moves lines again, and no rank goes
// over the limit.
TEST(Engine, AnOrbitsSecondPassMovesNothingWhileTheMemoryLimitHasRoom) {
  const std::string dir = write_turn_phantom("again");
  const std::array<int, 3> dims{96, 88, 96};
  std::vector<json> orbit;
  for (int pass = 0; pass < 2; ++pass)
    for (int az = -24; az <= 24; az += 6) {  // z principal throughout
      json r = turn_view("again", az);
      r["method"] = "1d";  // even cuts: the balanced ones follow measured times, which differ run to run
      orbit.push_back(r);
    }
  const size_t second = orbit.size() / 2;
  auto largest_resident = [](const std::vector<Frame>& frames) {
    int64_t m = 0;
    for (const Frame& fr : frames)
      for (const json& rank : fr.header["ranks"]) m = std::max(m, rank["resident_bytes"].get<int64_t>());
    return m;
  };
  auto moved_from = [](const std::vector<Frame>& frames, size_t n0) {
    int64_t m = 0;
    for (size_t n = n0; n < frames.size(); ++n) m += frames[n].header["bytes_moved"].get<int64_t>();
    return m;
  };
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    const RunOptions within{Residency::distributed, size_t(1) << 33, false, false};
    const std::vector<Frame> kept = run_engine(P, dir, orbit, within);
    const std::vector<Frame> grown = run_engine(P, dir, orbit, {Residency::distributed});
    for (size_t n = 0; n < orbit.size(); ++n) {
      ASSERT_TRUE(grown[n].header["ok"].get<bool>()) << grown[n].header.dump();
      ASSERT_EQ(grown[n].header["partition"]["principal_axis"], "z");
      EXPECT_EQ(max_diff(grown[n].payload, kept[n].payload), 0.0) << "frame " << n << ": the same pixels";
      if (n >= second) {
        EXPECT_FALSE(grown[n].header["repartitioned"].get<bool>()) << "frame " << n << ": " << grown[n].header.dump();
      }
    }
    EXPECT_GT(moved_from(kept, second), 0) << "within the margin, the second pass moves lines again";
    EXPECT_EQ(moved_from(grown, second), 0) << "with room, it moves nothing";
    // A limit that holds the stores within their margin and the frame, and not the room for the other axes'
    // modules that growing needs beside them (Engine::store_room). The engine counts a frame's buffers as at
    // least its estimate (admit_buffers()); the status reports those held.
    std::vector<json> with_status = orbit;
    with_status.push_back(json{{"v", 1}, {"type", "status"}});
    const int64_t buffers = run_engine(P, dir, with_status, within).back().header["datasets"][0]["buffer_bytes"].get<int64_t>();
    const int64_t estimate = int64_t(frame_buffer_estimate(48, 40, ImageFormat::raw_float, dims, P));
    const int64_t limit = largest_resident(kept) + std::max<int64_t>(0, estimate - buffers);
    const std::vector<Frame> tight = run_engine(P, dir, orbit, {Residency::distributed, size_t(limit)});
    for (size_t n = 0; n < orbit.size(); ++n) {
      ASSERT_TRUE(tight[n].header["ok"].get<bool>()) << tight[n].header.dump();
      EXPECT_EQ(max_diff(tight[n].payload, kept[n].payload), 0.0) << "frame " << n;
    }
    EXPECT_LE(largest_resident(tight), limit);
    EXPECT_GT(moved_from(tight, second), 0) << "no room: the second pass moves lines again";
  }
}

// Three passes of an orbit of turn_view(name) in `step`-degree steps, with even cuts (the balanced ones
// follow measured times, which differ run to run).
std::vector<json> three_passes(const std::string& name, int step) {
  std::vector<json> orbit;
  for (int pass = 0; pass < 3; ++pass)
    for (int az = 0; az < 360; az += step) {
      json r = turn_view(name, az);
      r["method"] = "1d";
      orbit.push_back(r);
    }
  return orbit;
}

// Distributed, a budget with room, an orbit in 10-degree steps across both principal axes it meets: once
// the stores hold every view's lines, so do the encodings (ModuleRenderer::encode keeps the slices a module
// no longer takes while they are stored, and a slice it encodes again takes every line stored), so the
// third pass, its axis switches included, encodes nothing; the pixels are those of stores kept within
// their margin.
TEST(Engine, AnOrbitsThirdPassEncodesNothingOnceTheStoresHoldIt) {
  const std::string dir = write_turn_phantom("thrice");
  const std::vector<json> orbit = three_passes("thrice", 10);
  const size_t third = 2 * orbit.size() / 3;
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    const std::vector<Frame> grown = run_engine(P, dir, orbit, {Residency::distributed});
    const std::vector<Frame> kept = run_engine(P, dir, orbit, {Residency::distributed, size_t(1) << 33, true, false});
    const std::vector<Frame> serial = run_engine(1, dir, orbit, {Residency::replicated});
    std::set<std::string> axes;
    for (size_t n = 0; n < orbit.size(); ++n) {
      ASSERT_TRUE(grown[n].header["ok"].get<bool>()) << grown[n].header.dump();
      EXPECT_EQ(max_diff(grown[n].payload, serial[n].payload), 0.0) << "frame " << n << ": grown against serial";
      EXPECT_EQ(max_diff(kept[n].payload, serial[n].payload), 0.0) << "frame " << n << ": kept against serial";
      EXPECT_EQ(max_diff(grown[n].payload, kept[n].payload), 0.0) << "frame " << n << ": the same pixels";
      if (n < third) continue;
      axes.insert(grown[n].header["partition"]["principal_axis"].get<std::string>());
      EXPECT_FALSE(grown[n].header["repartitioned"].get<bool>()) << "frame " << n;
      for (const json& rank : grown[n].header["ranks"])
        EXPECT_EQ(rank["encode_rle_ms"].get<double>(), 0.0) << "frame " << n << ": " << grown[n].header["partition"].dump();
    }
    EXPECT_EQ(axes.size(), 2u) << "the orbit crosses both axes";
  }
}

// Distributed, a budget with room, an orbit in 4-degree steps (slow enough for the modules to move ahead of
// each turn, place_modules_ahead()): the moves ahead keep what the stores hold, as a repartition's do, so
// once the stores hold the orbit the third pass moves nothing at all, its turns included; the pixels are
// the serial renderer's. (With the moves ahead laid out within the margin, each pass gave back the lines
// the turn's frame had grown the stores by, and moved them again ahead of the next turn.)
TEST(Engine, AnOrbitsThirdPassMovesNothingAheadOfItsTurns) {
  const std::string dir = write_turn_phantom("ahead");
  const std::vector<json> orbit = three_passes("ahead", 4);
  const size_t third = 2 * orbit.size() / 3;
  const std::vector<Frame> serial = run_engine(1, dir, orbit, {Residency::replicated});
  for (int P : {2, 3}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    const std::vector<Frame> grown = run_engine(P, dir, orbit, {Residency::distributed});
    std::set<std::string> axes;
    int64_t moved_first = 0;
    for (size_t n = 0; n < orbit.size(); ++n) {
      ASSERT_TRUE(grown[n].header["ok"].get<bool>()) << grown[n].header.dump();
      EXPECT_EQ(max_diff(grown[n].payload, serial[n].payload), 0.0) << "frame " << n << ": against serial";
      int64_t moved = 0;
      for (const json& rank : grown[n].header["ranks"]) moved += rank["bytes_moved"].get<int64_t>();
      if (n < third) {
        if (n < orbit.size() / 3) moved_first += moved;
        continue;
      }
      axes.insert(grown[n].header["partition"]["principal_axis"].get<std::string>());
      EXPECT_EQ(moved, 0) << "frame " << n << " (azimuth " << orbit[n]["view"]["azimuth"] << ")";
    }
    EXPECT_GT(moved_first, 0) << "the first pass fills the stores";
    EXPECT_EQ(axes.size(), 2u) << "the orbit crosses both axes";
  }
}

TEST(Engine, LeastRecentlyUsedDatasetIsEvictedOverTheMemoryLimit) {
  const std::string dir = write_phantom(test::make_blobs(20, 18, 16), "first");
  write_phantom(test::make_blobs(22, 18, 14), "second");
  auto render = [](const char* name) {
    return json{{"v", 1}, {"type", "render"}, {"dataset", name}, {"width", 16}, {"height", 16}, {"format", "raw"}};
  };
  json status = {{"v", 1}, {"type", "status"}};
  // A limit that holds one distributed data set (and its frame's buffers) but not two: only the
  // one in use stays resident.
  const size_t limit = 60000 + frame_buffer_estimate(16, 16, ImageFormat::raw_rgba8, {22, 18, 14}, 2);
  std::vector<Frame> f = run_engine(2, dir, {render("first"), status, render("second"), status, render("first")},
                                    {Residency::distributed, limit});
  ASSERT_TRUE(f[0].header["ok"].get<bool>());
  ASSERT_EQ(f[1].header["datasets"].size(), 1u);
  EXPECT_EQ(f[1].header["datasets"][0]["name"], "first");
  ASSERT_EQ(f[3].header["datasets"].size(), 1u);
  EXPECT_EQ(f[3].header["datasets"][0]["name"], "second");
  EXPECT_TRUE(f[4].header["ok"].get<bool>()) << "an evicted data set loads again on demand";
  EXPECT_EQ(f[4].payload, f[0].payload);
  // A generous limit keeps both.
  f = run_engine(2, dir, {render("first"), render("second"), status});
  EXPECT_EQ(f[2].header["datasets"].size(), 2u);
  // Distributed, the least recently used data set's modules give way before its slab: at the smallest
  // limit that keeps both (found by bisection), the first one stays, and its next frame moves its modules
  // again, with the same pixels. Evicting it whole instead (its modules kept until then) needs a larger limit.
  const std::vector<json> both = {render("first"), render("second"), status, render("first")};
  auto keeps_both = [&](size_t l, std::vector<Frame>* out) {
    *out = run_engine(2, dir, both, {Residency::distributed, l});
    return (*out)[1].header["ok"].get<bool>() && (*out)[2].header["datasets"].size() == 2u;
  };
  size_t lo = 1000, hi = size_t(1) << 24;  // lo drops the first one (or refuses), hi keeps both
  std::vector<Frame> g;
  ASSERT_TRUE(keeps_both(hi, &g));
  ASSERT_FALSE(keeps_both(lo, &g));
  while (hi - lo > 1) {
    const size_t mid = lo + (hi - lo) / 2;
    (keeps_both(mid, &g) ? hi : lo) = mid;
  }
  ASSERT_TRUE(keeps_both(hi, &g));
  ASSERT_TRUE(g[3].header["ok"].get<bool>()) << g[3].header.dump();
  EXPECT_TRUE(g[3].header["repartitioned"].get<bool>()) << "its modules gave way and move again";
  EXPECT_GT(g[3].header["bytes_moved"].get<int64_t>(), 0);
  EXPECT_EQ(g[3].payload, g[0].payload);
}

// The per-request buffers (engine/frame_memory.h): the estimate bounds what they hold, for
// every method, format and background at P = 1..3; status reports them.
TEST(Engine, FrameBufferEstimateBoundsTheBuffersHeld) {
  Volume vol = test::make_blobs(30, 22, 18);
  const std::string dir = write_phantom(vol, "buffers");
  json status = {{"v", 1}, {"type", "status"}};
  double worst = 0;  // largest held / estimate seen
  for (int P : {1, 2, 3}) {
    for (const std::string& method : partition_method_names()) {
      for (auto [format, image_format] : {std::pair{"png", ImageFormat::png}, std::pair{"raw", ImageFormat::raw_rgba8},
                                          std::pair{"float", ImageFormat::raw_float}}) {
        for (auto [background, zoom] : {std::pair{false, 1.5}, std::pair{true, 1.5}, std::pair{false, 8.0}}) {
          // (at zoom 8 the volume covers the whole frame)
          json r = {{"v", 1}, {"type", "render"}, {"dataset", "buffers"}, {"width", 160}, {"height", 120},
                    {"view", {{"azimuth", 30}, {"elevation", 20}, {"zoom", zoom}}}, {"method", method},
                    {"format", format}};
          if (method == "2d" || method == "2d-balanced") r["grid"] = {P, 1};
          if (background) r["background"] = {0.1, 0.2, 0.3};
          std::vector<Frame> f = run_engine(P, dir, {r, status});
          ASSERT_TRUE(f[0].header["ok"].get<bool>()) << f[0].header.dump();
          const int64_t held = f[1].header["datasets"][0]["buffer_bytes"].get<int64_t>();
          const size_t estimate = frame_buffer_estimate(160, 120, image_format, vol.dims, P);
          EXPECT_GT(held, 0);
          EXPECT_LE(size_t(held), estimate) << method << " " << format << " P = " << P;
          worst = std::max(worst, double(held) / estimate);
        }
      }
    }
  }
  // Every compositing strategy, with every partition it combines (the others are refused by name).
  for (const std::string& strategy : composite_strategy_names()) {
    int combined = 0;
    for (const std::string& method : partition_method_names()) {
      json r = {{"v", 1}, {"type", "render"}, {"dataset", "buffers"}, {"width", 160}, {"height", 120},
                {"view", {{"azimuth", 30}, {"elevation", 20}, {"zoom", 1.5}}}, {"compositing", strategy},
                {"method", method}, {"format", "float"}};
      if (method == "2d" || method == "2d-balanced") r["grid"] = {1, 2};
      std::vector<Frame> f = run_engine(2, dir, {r, status});
      if (!f[0].header["ok"].get<bool>()) {
        EXPECT_EQ(f[0].header["error"]["field"], "compositing") << strategy << " " << method;
        continue;
      }
      ++combined;
      const int64_t held = f[1].header["datasets"][0]["buffer_bytes"].get<int64_t>();
      const size_t estimate = frame_buffer_estimate(160, 120, ImageFormat::raw_float, vol.dims, 2);
      EXPECT_LE(size_t(held), estimate) << strategy << " " << method;
      worst = std::max(worst, double(held) / estimate);
    }
    EXPECT_GT(combined, 0) << strategy << " combines no partition method";
  }
  std::printf("largest buffers held / estimate: %.2f\n", worst);
}

TEST(Engine, AFrameOverTheMemoryLimitIsRefusedAndBuffersAreReleased) {
  Volume vol = test::make_blobs(20, 18, 16);
  const std::string dir = write_phantom(vol, "frames");
  write_phantom(test::make_blobs(22, 18, 14), "other");
  auto render = [](const char* name, int side) {
    return json{{"v", 1}, {"type", "render"}, {"dataset", name}, {"width", side}, {"height", side}, {"format", "float"}};
  };
  json status = {{"v", 1}, {"type", "status"}};
  const size_t limit = frame_buffer_estimate(256, 256, ImageFormat::raw_float, vol.dims, 2) + (size_t(1) << 20);
  std::vector<Frame> f = run_engine(
      2, dir, {render("frames", 512), render("frames", 32), render("frames", 256), status, render("other", 256), status,
               render("frames", 32), status},
      {Residency::replicated, limit});
  // 512 x 512 does not fit: refused with the limit named, and the engine keeps serving.
  ASSERT_FALSE(f[0].header["ok"].get<bool>());
  EXPECT_EQ(f[0].header["error"]["code"], "too_large");
  EXPECT_EQ(f[0].header["error"]["field"], "width");
  EXPECT_NE(f[0].header["error"]["message"].get<std::string>().find("--memory-limit-mb"), std::string::npos)
      << f[0].header["error"]["message"];
  EXPECT_TRUE(f[1].header["ok"].get<bool>()) << f[1].header.dump();
  ASSERT_TRUE(f[2].header["ok"].get<bool>()) << f[2].header.dump();
  const int64_t big = f[3].header["datasets"][0]["buffer_bytes"].get<int64_t>();
  EXPECT_GE(big, int64_t(256) * 256 * 16) << "a 256 x 256 float frame holds at least its image";
  // The other data set's large frame does not fit beside the first one's buffers: the least
  // recently used data set gives its buffers back and keeps its voxels.
  ASSERT_TRUE(f[4].header["ok"].get<bool>()) << f[4].header.dump();
  ASSERT_EQ(f[5].header["datasets"].size(), 2u) << f[5].header.dump();
  std::set<std::string> listed;
  for (const json& d : f[5].header["datasets"]) {
    listed.insert(d["name"].get<std::string>());
    if (d["name"] == "frames") EXPECT_EQ(d["buffer_bytes"].get<int64_t>(), 0);
    else EXPECT_GE(d["buffer_bytes"].get<int64_t>(), int64_t(256) * 256 * 16);
  }
  EXPECT_EQ(listed, (std::set<std::string>{"frames", "other"}));
  // A frame 64 times smaller than the buffers held gives them back before it runs.
  ASSERT_TRUE(f[6].header["ok"].get<bool>());
  f = run_engine(2, dir, {render("frames", 256), render("frames", 32), status}, {Residency::replicated, limit});
  ASSERT_TRUE(f[1].header["ok"].get<bool>());
  EXPECT_LT(f[2].header["datasets"][0]["buffer_bytes"].get<int64_t>() * 16, big);
}

TEST(Engine, UnloadDropsADataSetOnEveryRank) {
  const std::string dir = write_phantom(test::make_blobs(20, 18, 16), "gone");
  json load = {{"v", 1}, {"type", "load"}, {"dataset", "gone"}};
  json unload = {{"v", 1}, {"type", "unload"}, {"dataset", "gone"}};
  json status = {{"v", 1}, {"type", "status"}};
  json render = {{"v", 1}, {"type", "render"}, {"dataset", "gone"}, {"width", 16}, {"height", 16}, {"format", "raw"}};
  std::vector<Frame> f = run_engine(3, dir, {load, unload, status, unload, render});
  ASSERT_TRUE(f[1].header["ok"].get<bool>()) << f[1].header.dump();
  EXPECT_TRUE(f[1].header["unloaded"].get<bool>());
  EXPECT_TRUE(f[2].header["datasets"].empty()) << f[2].header.dump();
  EXPECT_FALSE(f[3].header["unloaded"].get<bool>()) << "a second unload finds nothing";
  EXPECT_TRUE(f[4].header["ok"].get<bool>()) << "it loads again on demand";
}

// Blend modes (render/blend.h) through the engine: every method at P = 1..8 in both
// residencies equals the serial renderer; mip and minip merge by max, bit for bit
// everywhere, average's sums regroup where slabs meet (within 1e-6). Switching the
// mode back and forth re-encodes, and column_warp_over refuses a projection.
TEST(Engine, BlendModesEqualSerialForEveryMethodAndResidency) {
  Volume vol = test::make_blobs(29, 23, 19, {1, 1.2, 1.5});
  vol.value_range = {0, 255};
  const std::string dir = write_phantom(vol, "blend");
  Renderer serial(std::make_shared<Volume>(load_volume(dir + "/blend.json")));
  const TransferFunction tf = test::ramp_tf(true, true);  // shaded: the projections ignore it
  serial.set_transfer_function(tf);
  const std::vector<std::array<double, 2>> views = {{20, 10}, {135, 45}};
  const std::vector<std::string> modes = {"mip", "composite", "minip", "average"};  // back and forth: re-encodes
  for (const std::string& method : partition_method_names()) {
    for (int P : {1, 2, 3, 4, 7, 8}) {
      for (const RunOptions& residency : kResidencies) {
        std::vector<json> reqs;
        for (const std::string& m : modes)
          for (const auto& v : views)
            reqs.push_back({{"v", 1}, {"type", "render"}, {"id", reqs.size()}, {"dataset", "blend"}, {"blend", m},
                            {"view", {{"azimuth", v[0]}, {"elevation", v[1]}}}, {"width", 40}, {"height", 36},
                            {"transfer_function", tf_json(tf)}, {"method", method}, {"format", "float"}});
        const std::vector<Frame> frames = run_engine(P, dir, reqs, residency);
        const bool merge = method == "1d" || method == "sheared" || method == "1d-balanced";
        for (size_t n = 0; n < reqs.size(); ++n) {
          const std::string m = reqs[n]["blend"];
          SCOPED_TRACE(method + " " + m + " P=" + std::to_string(P) + " " + label(residency) + " view " +
                       std::to_string(n % views.size()));
          ASSERT_TRUE(frames[n].header["ok"].get<bool>()) << frames[n].header.dump();
          const View v = test_view(views[n % views.size()]);
          RenderOptions o;
          o.blend = blend_mode_from_name(m);
          const double d = max_diff(frames[n].payload, encode_image(serial.render(v, o), ImageFormat::raw_float));
          if (merge || m == "mip" || m == "minip") EXPECT_EQ(d, 0.0);
          else EXPECT_LE(d, 1e-5);
        }
      }
    }
  }
  json bad = {{"v", 1}, {"type", "render"}, {"dataset", "blend"}, {"blend", "mip"}, {"method", "2d"},
              {"grid", {2, 1}}, {"compositing", "column_warp_over"}, {"width", 16}, {"height", 16}};
  const std::vector<Frame> f = run_engine(2, dir, {bad});
  EXPECT_EQ(f[0].header["error"]["field"], "compositing") << f[0].header.dump();
  EXPECT_NE(f[0].header["error"]["message"].get<std::string>().find("column_over_merge"), std::string::npos);
}

// Interpolated slices (quality.slice_samples, render/interpolated_slices.h): every method at several
// P in both residencies equals the serial renderer with the same setting (merge methods bit for
// bit), along a coarse z (slabs interpolated with their halo) and a coarse x; the setting changes
// the image, 3 is capped to what the spacing allows (2), and unload drops the interpolated copy.
TEST(Engine, SliceSamplesEqualSerialForEveryMethodAndResidency) {
  const TransferFunction tf = test::ramp_tf(true, true);
  for (const Vec3 spacing : {Vec3{1, 1.2, 2.5}, Vec3{2, 1, 1.1}}) {
    Volume vol = test::make_blobs(23, 19, 17, spacing);
    vol.value_range = {0, 255};
    const std::string dir = write_phantom(vol, "slices");
    Renderer serial(std::make_shared<Volume>(load_volume(dir + "/slices.json")));
    serial.set_transfer_function(tf);
    const std::vector<std::array<double, 2>> views = {{20, 10}, {100, 5}, {135, 60}};
    for (const std::string& method : partition_method_names()) {
      for (int P : {1, 2, 3, 5}) {
        for (const RunOptions& residency : kResidencies) {
          std::vector<json> reqs;
          for (int samples : {2, 3})
            for (const auto& v : views)
              reqs.push_back({{"v", 1}, {"type", "render"}, {"id", reqs.size()}, {"dataset", "slices"},
                              {"quality", {{"slice_samples", samples}}},
                              {"view", {{"azimuth", v[0]}, {"elevation", v[1]}}}, {"width", 40}, {"height", 36},
                              {"transfer_function", tf_json(tf)}, {"method", method}, {"format", "float"}});
          const std::vector<Frame> frames = run_engine(P, dir, reqs, residency);
          const bool merge = method == "1d" || method == "sheared" || method == "1d-balanced";
          for (size_t n = 0; n < reqs.size(); ++n) {
            SCOPED_TRACE(method + " P=" + std::to_string(P) + " " + label(residency) + " request " +
                         std::to_string(n) + " spacing " + std::to_string(spacing.x) + "," + std::to_string(spacing.z));
            ASSERT_TRUE(frames[n].header["ok"].get<bool>()) << frames[n].header.dump();
            const View v = test_view(views[n % views.size()]);
            RenderOptions o;
            o.slice_samples = 2;  // 3 is capped to 2 by the spacing
            const std::vector<unsigned char> want = encode_image(serial.render(v, o), ImageFormat::raw_float);
            const double d = max_diff(frames[n].payload, want);
            if (merge) EXPECT_EQ(d, 0.0) << "merge methods must be bitwise equal";
            else EXPECT_LE(d, 1e-5);
            if (P == 1 && residency.residency == Residency::distributed && method == "1d") {
              EXPECT_GT(max_diff(want, encode_image(serial.render(v, RenderOptions{}), ImageFormat::raw_float)), 1e-3)
                  << "interpolated slices change the image";
            }
          }
        }
      }
    }
  }
  Volume vol = test::make_blobs(12, 10, 8, {1, 1, 2});
  const std::string dir = write_phantom(vol, "slices_unload");
  const json render = {{"v", 1}, {"type", "render"}, {"dataset", "slices_unload"}, {"width", 16}, {"height", 16},
                       {"quality", {{"slice_samples", 2}}}, {"format", "float"}};
  const std::vector<Frame> f = run_engine(2, dir, {render, {{"v", 1}, {"type", "unload"}, {"dataset", "slices_unload"}},
                                                   {{"v", 1}, {"type", "status"}}});
  ASSERT_TRUE(f[0].header["ok"].get<bool>()) << f[0].header.dump();
  EXPECT_TRUE(f[1].header["unloaded"].get<bool>()) << "the interpolated copy is the one resident";
  EXPECT_EQ(f[2].header.dump().find("slices_unload"), std::string::npos) << f[2].header.dump();
}

}  // namespace
}  // namespace sw
