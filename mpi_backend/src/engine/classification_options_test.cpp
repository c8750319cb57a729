// classification_options_test.cpp: gradient opacity, classes placed for the TF (full-range u16 and
// float data), the crop box and clip planes through the engine: every partition method, both
// residencies, P = 1, 2, 3, 4, 7, 8, equal to the serial renderer (bitwise for the merge methods),
// with the options changing from frame to frame in one session.
#include <gtest/gtest.h>

#include <filesystem>
#include <cstring>
#include <fstream>

#include "comm/loopback_comm.h"
#include "engine/engine.h"
#include "phantoms.h"
#include "io/volume_io.h"
#include "protocol/request_schema.h"
#include "io/image_io.h"
#include "render/blend.h"
#include "render/renderer.h"

namespace sw {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// Writes `v` as raw `dtype` voxels + JSON sidecar into the test folder; returns the folder.
std::string write_volume(const Volume& v, const std::string& name, ScalarType dtype) {
  fs::path dir = fs::temp_directory_path() / ("sw-options-test-" + std::to_string(::getpid()));
  fs::create_directories(dir);
  std::vector<char> bytes;
  for (float x : v.data) {
    if (dtype == ScalarType::u16) {
      const uint16_t s = static_cast<uint16_t>(x);
      bytes.insert(bytes.end(), reinterpret_cast<const char*>(&s), reinterpret_cast<const char*>(&s) + 2);
    } else {
      bytes.insert(bytes.end(), reinterpret_cast<const char*>(&x), reinterpret_cast<const char*>(&x) + 4);
    }
  }
  const std::string file = name + ".raw";
  std::ofstream(dir / file, std::ios::binary).write(bytes.data(), bytes.size());
  json meta = {{"file", file}, {"dims", v.dims}, {"dtype", dtype == ScalarType::u16 ? "uint16" : "float32"},
               {"endianness", "little"}, {"spacing", {v.spacing.x, v.spacing.y, v.spacing.z}}};
  std::ofstream(dir / (name + ".json")) << meta.dump();
  return dir.string();
}

// Rank 0's replies to `reqs`, served in order by one engine on P loopback ranks.
std::vector<Reply> run_session(int P, const std::string& dir, Residency residency, const std::vector<json>& reqs) {
  std::vector<Reply> replies(reqs.size());
  run_loopback(P, [&](Communicator& comm) {
    EngineSettings s;
    s.catalog.dirs = {dir};
    s.residency = residency;
    Engine engine(comm, s);
    for (size_t n = 0; n < reqs.size(); ++n) {
      Reply r = engine.handle(parse_request(reqs[n], P));
      if (comm.rank() == 0) replies[n] = std::move(r);
    }
  });
  return replies;
}

// `reqs` served by every partition method at P = 1, 2, 3, 4, 7, 8 in both residencies (the pool's
// exactness rule); `check(method, P, residency, replies)` compares each session with the serial images.
template <class Check>
void for_every_session(const std::string& dir, const std::vector<json>& reqs, const Check& check) {
  for (const std::string& method : partition_method_names())
    for (int P : {1, 2, 3, 4, 7, 8})
      for (const Residency residency : {Residency::distributed, Residency::replicated}) {
        std::vector<json> with_method = reqs;
        for (json& req : with_method) req["method"] = method;
        check(method, P, residency, run_session(P, dir, residency, with_method));
      }
}

// Blobs scaled over the whole u16 range, with a plateau of one value (the spike's) inside.
Volume wide_blobs(float scale, float offset, float spike) {
  Volume v = test::make_blobs(23, 19, 17, {1, 1.2, 1.5});
  for (float& x : v.data) x = x * scale + offset;
  test::fill_box(v, 4, 9, 5, 11, 6, 12, spike);
  return v;
}

struct Case {
  json tf;             // transfer function
  json crop, clip;     // null or the request's fields
  RenderOptions serial_options() const {
    RenderOptions o;
    if (!crop.is_null()) {
      for (int a = 0; a < 3; ++a) o.crop.min[a] = crop["min"][a], o.crop.max[a] = crop["max"][a];
    }
    if (!clip.is_null())
      for (const json& p : clip) o.clip_planes.push_back({{p["normal"][0], p["normal"][1], p["normal"][2]}, p["offset"]});
    return o;
  }
};

json tf_with(double lo, double hi, double spike, double half_width, bool gradient, bool shading) {
  json tf = {{"domain", "absolute"},
             {"opacity", {{lo, 0}, {spike - half_width, 0.3}, {spike, 1}, {spike + half_width, 0.3}, {hi, 0.5}}},
             {"color", {{lo, 1, 0.3, 0.1}, {hi, 0.2, 0.4, 1}}},
             {"shading", {{"enabled", shading}}}};
  if (gradient) tf["gradient_opacity"] = {{0, 0.1}, {0.2, 0.1}, {0.45, 1}, {1, 1}};
  return tf;
}

TEST(ClassificationOptions, EveryOptionEveryMethodAndResidencyEqualsSerialAtAnyP) {
  // Full-range u16 (65536 values: classes placed for the TF) and float data, each with a one-value spike.
  const Volume u16 = wide_blobs(200, 4000, 40007);
  Volume u16_full = u16;
  u16_full.data[0] = 0, u16_full.data[1] = 65535;
  const Volume f32 = wide_blobs(0.01f, -0.75f, 0.8125f);
  const std::string dir = write_volume(u16_full, "wide", ScalarType::u16);
  write_volume(f32, "real", ScalarType::f32);
  const json crop = {{"min", {0.1, 0, 0.2}}, {"max", {0.55, 0.9, 1}}};
  const json clip = {{{"normal", {0.7, -0.5, 0.2}}, {"offset", 1.5}}, {{"normal", {0, 0, -1}}, {"offset", 8}}};
  struct Data {
    const char* name;
    double lo, hi, spike, half;  // TF breakpoints in the data's values
  };
  const Data sets[] = {{"wide", 4000, 56000, 40007, 1}, {"real", -0.75, 1.8, 0.8125, 1e-4}};
  std::vector<std::pair<const Data*, Case>> cases;
  for (const Data& d : sets) {
    cases.push_back({&d, {tf_with(d.lo, d.hi, d.spike, d.half, false, false), nullptr, nullptr}});
    cases.push_back({&d, {tf_with(d.lo, d.hi, d.spike, d.half, true, false), nullptr, nullptr}});
    cases.push_back({&d, {tf_with(d.lo, d.hi, d.spike, d.half, false, true), crop, nullptr}});
    cases.push_back({&d, {tf_with(d.lo, d.hi, d.spike, d.half, true, true), crop, clip}});
  }
  const double views[][2] = {{25, 15}, {100, -20}};
  std::vector<Renderer> serial;
  for (const std::string name : {"wide", "real"}) {
    Volume loaded = load_volume(dir + "/" + name + ".json");
    serial.emplace_back(std::make_shared<Volume>(loaded));
  }
  std::vector<std::vector<float>> want;  // the serial images as the reply's float encoding
  std::vector<json> reqs;
  for (const auto& [d, c] : cases)
    for (const auto& v : views) {
      json req = {{"v", 1}, {"type", "render"}, {"dataset", d->name}, {"view", {{"azimuth", v[0]}, {"elevation", v[1]}}},
                  {"width", 36}, {"height", 32}, {"transfer_function", c.tf}, {"format", "float"}};
      if (!c.crop.is_null()) req["crop"] = c.crop;
      if (!c.clip.is_null()) req["clip_planes"] = c.clip;
      reqs.push_back(req);
      Renderer& r = serial[d == &sets[0] ? 0 : 1];
      r.set_transfer_function(transfer_function_from_json(c.tf));
      View view;
      view.azimuth = v[0];
      view.elevation = v[1];
      view.width = 36;
      view.height = 32;
      const std::vector<unsigned char> bytes = encode_image(r.render(view, c.serial_options()), ImageFormat::raw_float);
      want.emplace_back(bytes.size() / sizeof(float));
      std::memcpy(want.back().data(), bytes.data(), bytes.size());
      double alpha = 0;
      for (size_t n = 3; n < want.back().size(); n += 4) alpha += want.back()[n];
      EXPECT_GT(alpha, 1.0) << "every case renders something: " << req.dump();
    }
  for_every_session(dir, reqs, [&](const std::string& method, int P, Residency residency,
                                   const std::vector<Reply>& replies) {
        const bool merge = method == "1d" || method == "sheared" || method == "1d-balanced";
        for (size_t n = 0; n < reqs.size(); ++n) {
          SCOPED_TRACE(method + " P=" + std::to_string(P) + " " + residency_name(residency) + " " + reqs[n].dump());
          ASSERT_TRUE(replies[n].header["ok"].get<bool>()) << replies[n].header.dump();
          ASSERT_EQ(replies[n].payload.size(), want[n].size() * sizeof(float));
          const float* got = reinterpret_cast<const float*>(replies[n].payload.data());
          double d = 0;
          for (size_t i = 0; i < want[n].size(); ++i) d = std::max(d, double(std::fabs(got[i] - want[n][i])));
          if (merge) EXPECT_EQ(d, 0.0) << "merge methods are bitwise serial";
          else EXPECT_LE(d, 1e-5);
        }
      });
}

// The projections over classes placed for the TF (full-range u16, float) and with gradient bins, with a
// crop and a clip plane: every method and residency at P = 1, 2, 3, 4, 7, 8 equals the serial renderer
// (mip and minip bit for bit; average within float regrouping).
TEST(ClassificationOptions, ProjectionsOfPlacedClassesWithGradientBinsEqualSerialAtAnyP) {
  Volume u16 = wide_blobs(200, 4000, 40007);
  u16.data[0] = 0, u16.data[1] = 65535;
  const std::string dir = write_volume(u16, "pwide", ScalarType::u16);
  write_volume(wide_blobs(0.01f, -0.75f, 0.8125f), "preal", ScalarType::f32);
  const json crop = {{"min", {0.05, 0, 0.1}}, {"max", {0.8, 1, 1}}};
  const json clip = {{{"normal", {0.3, 0.8, -0.2}}, {"offset", 3}}};
  std::vector<json> reqs;
  std::vector<std::vector<unsigned char>> want;
  for (const std::string name : {"pwide", "preal"}) {
    Renderer serial(std::make_shared<Volume>(load_volume(dir + "/" + name + ".json")));
    const bool wide = name == "pwide";
    const json tf = wide ? tf_with(4000, 56000, 40007, 1, true, false) : tf_with(-0.75, 1.8, 0.8125, 1e-4, true, false);
    serial.set_transfer_function(transfer_function_from_json(tf));
    for (const std::string mode : {"mip", "minip", "average"}) {
      json req = {{"v", 1}, {"type", "render"}, {"dataset", name}, {"view", {{"azimuth", 25}, {"elevation", 15}}},
                  {"width", 36}, {"height", 32}, {"transfer_function", tf}, {"format", "float"}, {"blend", mode},
                  {"crop", crop}, {"clip_planes", clip}};
      reqs.push_back(req);
      Case c{tf, crop, clip};
      RenderOptions o = c.serial_options();
      o.blend = blend_mode_from_name(mode);
      View view;
      view.azimuth = 25, view.elevation = 15, view.width = 36, view.height = 32;
      want.push_back(encode_image(serial.render(view, o), ImageFormat::raw_float));
    }
  }
  for_every_session(dir, reqs, [&](const std::string& method, int P, Residency residency,
                                   const std::vector<Reply>& replies) {
        for (size_t n = 0; n < reqs.size(); ++n) {
          SCOPED_TRACE(method + " P=" + std::to_string(P) + " " + residency_name(residency) + " " +
                       reqs[n]["dataset"].get<std::string>() + " " + reqs[n]["blend"].get<std::string>());
          ASSERT_TRUE(replies[n].header["ok"].get<bool>()) << replies[n].header.dump();
          ASSERT_EQ(replies[n].payload.size(), want[n].size());
          const float* got = reinterpret_cast<const float*>(replies[n].payload.data());
          const float* w = reinterpret_cast<const float*>(want[n].data());
          double d = 0, alpha = 0;
          // Compared premultiplied: the float reply's colour is straight, and a pixel of alpha 1e-10
          // (average's mean a hair above the TF's first point) has the TF's colour where 0 has none.
          for (size_t i = 0; i < want[n].size() / sizeof(float); i += 4)
            for (int c = 0; c < 4; ++c) {
              const bool straight = c == 3 || reqs[n]["blend"] != "average";  // mip, minip: bit for bit as sent
              const float a = straight ? 1.0f : got[i + 3], b = straight ? 1.0f : w[i + 3];
              d = std::max(d, double(std::fabs(got[i + c] * a - w[i + c] * b)));
            }
          for (size_t i = 3; i < want[n].size() / sizeof(float); i += 4) alpha += w[i];
          EXPECT_GT(alpha, 1.0) << "the projection shows something";
          if (reqs[n]["blend"] != "average") EXPECT_EQ(d, 0.0);
          else EXPECT_LE(d, 1e-5);
        }
      });
}

// Distributed residency: voxels outside the crop box are neither stored nor moved.
TEST(ClassificationOptions, CroppedVoxelsAreNotMovedBetweenRanks) {
  const Volume v = wide_blobs(200, 4000, 40007);
  const std::string dir = write_volume(v, "moved", ScalarType::u16);
  json req = {{"v", 1}, {"type", "render"}, {"dataset", "moved"}, {"view", {{"azimuth", 30}, {"elevation", 10}}},
              {"width", 32}, {"height", 32}, {"method", "1d"}, {"format", "float"},
              {"transfer_function", tf_with(4000, 56000, 40007, 1, false, false)}};
  json cropped = req;
  cropped["crop"] = {{"min", {0, 0, 0}}, {"max", {0.4, 1, 1}}};
  for (const int P : {2, 3}) {
    int64_t moved[2] = {0, 0};
    for (int c = 0; c < 2; ++c)
      moved[c] = run_session(P, dir, Residency::distributed, {c ? cropped : req})[0].header["bytes_moved"].get<int64_t>();
    EXPECT_GT(moved[0], 0) << "P " << P;
    EXPECT_LT(moved[1], moved[0] / 2) << "P " << P << ": 40% of x kept, the rest stays home";
  }
}

// Interactive frames keep the classes placed for the previous TF; the still frame after them
// classifies again and equals the serial renderer.
TEST(ClassificationOptions, InteractiveFramesKeepTheClassesAndTheStillFrameReclassifies) {
  Volume v = wide_blobs(200, 4000, 40007);
  v.data[0] = 0, v.data[1] = 65535;
  const std::string dir = write_volume(v, "drag16", ScalarType::u16);
  const json ramp = {{"domain", "absolute"}, {"opacity", {{4000, 0}, {56000, 0.3}}}, {"color", {{0, 1}}}};
  const json spike = tf_with(4000, 56000, 40007, 1, false, false);
  auto req = [&](const json& tf, bool interactive) {
    return json{{"v", 1}, {"type", "render"}, {"dataset", "drag16"}, {"view", {{"azimuth", 30}, {"elevation", 10}}},
                {"width", 32}, {"height", 32}, {"method", "1d"}, {"format", "float"}, {"transfer_function", tf},
                {"quality", {{"mode", interactive ? "interactive" : "still"}}}};
  };
  const std::vector<json> reqs = {req(ramp, false), req(spike, true), req(spike, true), req(spike, false)};
  Renderer serial(std::make_shared<Volume>(load_volume(dir + "/drag16.json")));
  serial.set_transfer_function(transfer_function_from_json(spike));
  View view;
  view.azimuth = 30, view.elevation = 10, view.width = 32, view.height = 32;
  const std::vector<unsigned char> want = encode_image(serial.render(view, RenderOptions{}), ImageFormat::raw_float);
  for (const Residency residency : {Residency::distributed, Residency::replicated})
    for (const int P : {1, 3}) {
      std::vector<std::vector<unsigned char>> got;
      for (Reply& r : run_session(P, dir, residency, reqs)) got.push_back(std::move(r.payload));
      SCOPED_TRACE(std::string(residency_name(residency)) + " P=" + std::to_string(P));
      EXPECT_NE(got[1], want) << "the drag's frames are evaluated at the ramp's classes (no class at 40007)";
      EXPECT_EQ(got[1], got[2]);
      EXPECT_EQ(got[3], want) << "the still frame classifies for the spike";
    }
}

// The TF parser's gradient_opacity limit is the schema's (the server reads the schema).
TEST(ClassificationOptions, GradientPointLimitIsTheSchemas) {
  EXPECT_EQ(schema_max_size("transfer_function.gradient_opacity"), kMaxGradientPoints);
  EXPECT_LE(2 * kMaxGradientPoints, size_t(kMaxGradientBins) + 1);  // each point and a step below it get a bin
}

}  // namespace
}  // namespace sw
