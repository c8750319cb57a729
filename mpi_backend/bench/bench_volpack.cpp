// bench_volpack.cpp: our serial shear-warp renderer against Lacroute's VolPack, same data, same run.
//
// For each data set (with its preset), image size, early-termination setting
// (off = 1.0, and --ert) and minimum voxel opacity (exact = 0 for both, which
// is also VolPack's default, and --min-opacity for both), renders an orbit of
// --views views (azimuth 0, 360/views, ... at --elevation) with both renderers
// and prints per-view wall times (median of --repeats) and the ratio
// ours/VolPack, then the medians. Before that, a phantom self-check shows that
// both renderers put the +x/+y/+z markers where image_from_voxel predicts.
// Also: peak and retained memory of each renderer built in a fresh child
// process, RMSE between the two 8-bit images at one view, and a side-by-side
// PNG (ours | VolPack) per data set. Everything goes to --json as well.
//
// What is timed: ours = Renderer::render (composite + warp + per-view tables;
// classification and run-length encoding are cached and built in a warm-up
// before timing). VolPack = vpRenderClassifiedVolume (vpClassifyVolume ran
// once before); vpShadeTable, which shaded presets need per view, is timed
// apart and reported as "shade" (ratio_with_shade includes it).
// Run on one core: taskset -c 1 build/bin/bench_volpack.
#include "bench_datasets.h"
#include "bench_paths.h"
#include <sched.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "render/renderer.h"
#include "transfer/transfer_function.h"
#include "io/volume_io.h"
#include "view/view.h"
#include "volpack_measure.h"
#include "volpack_phantom.h"
#include "volpack_render.h"

namespace fs = std::filesystem;
using nlohmann::json;
using swbench::median;

namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

using sw::bench::repo_root;

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream in(s);
  std::string item;
  while (std::getline(in, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

using sw::bench::preset_for;  // the preset each data set is benchmarked with

// Inserts `_tag` before the extension: a/b.png -> a/b_tag.png.
std::string tagged_path(const std::string& path, const std::string& tag) {
  fs::path p(path);
  return (p.parent_path() / (p.stem().string() + "_" + tag + p.extension().string())).string();
}

// One view per principal axis (z, x, y), so every run-length encoding is built.
std::vector<sw::View> axis_views(int size) {
  std::vector<sw::View> v(3);
  v[1].azimuth = 90;
  v[2].elevation = 90;
  for (sw::View& x : v) x.width = x.height = size;
  return v;
}

const char* kAxis = "xyz";

// Benchmark Settings
struct Settings {
  std::string data_dir;                 // directory of the volume JSON sidecars
  int views = 36;                       // orbit views
  double elevation = 20;                // orbit elevation, degrees
  std::vector<int> sizes{256, 512};     // square image sizes
  std::vector<std::string> datasets{"mrbrain", "engine"};
  double ert = 0.95;                    // the early-termination setting besides off (1.0)
  double min_opacity = 0.05;            // the min voxel opacity run besides exact (0)
  int repeats = 3;                      // renders per frame and renderer; the median is reported
  double compare_az = 30;               // azimuth of the view used for RMSE and the PNG
  std::string json_path;                // results file
  std::string side_by_side;             // PNG path (one per data set: _<dataset> is appended)
  bool memory = true;                   // measure memory in child processes
  std::vector<std::string> orbits{"y36"};  // named configurations run after the data sets (NamedOrbit)
};

// The views of one orbit: azimuth 360 i / views, i = 0..views-1, at one elevation.
struct OrbitPath {
  int views = 36;
  double elevation = 20;
};

// NamedOrbit Definition: one fixed configuration, run as it is whatever the
// other flags say (only --data, --repeats and --compare-az apply).
struct NamedOrbit {
  const char* name;                       // --orbit NAME
  const char* description;                // printed and in the JSON
  const char* dataset;                    // <data>/<dataset>.json
  sw::TransferFunction (*transfer_function)();
  OrbitPath path;
  int size;                               // square image
  double ert, min_opacity;                // both renderers
};

// y36's transfer function: an opaque bone ramp (opacity 0 at 0.40 of the
// value range to 1 at 0.45), white, Phong shaded with ct-bone's light and
// coefficients: grey, so both renderers composite one colour channel.
sw::TransferFunction bone_ramp() {
  sw::TransferFunction tf = sw::preset("ct-bone");
  tf.name = "bone-ramp";
  tf.opacity = {{0.40, 0.0}, {0.45, 1.0}};
  tf.color = {{0.0, {1.0, 1.0, 1.0}}, {1.0, {1.0, 1.0, 1.0}}};
  return tf;
}

// The named configurations. y36 is the independent comparison of issue 13
// (VolPack driven through its own API): an opaque bone surface on CThead
// orbited about y, the case a user orbits most.
const NamedOrbit kNamedOrbits[] = {
    {"y36", "cthead, opaque bone ramp (white, Phong), 36 views about y at elevation 0, 256x256, ERT 0.95, "
            "min opacity 0.05",
     "cthead", bone_ramp, {36, 0.0}, 256, 0.95, 0.05},
};

// Phantom Self-Check: both renderers, six views, for one phantom spacing.
json self_check(sw::Vec3 spacing, const std::string& png_path, bool* all_pass) {
  std::printf("== self-check: phantom 64^3 spacing %g,%g,%g, markers +x red (8 vox), +y green (6), +z blue (4); "
              "128x128\n",
              spacing.x, spacing.y, spacing.z);
  auto vol = std::make_shared<sw::Volume>(swbench::make_phantom(spacing));
  sw::TransferFunction tf = swbench::phantom_transfer_function();
  swbench::VolpackRenderer vp(*vol, tf, 0.0);
  sw::Renderer ours(vol);
  ours.set_transfer_function(tf);
  json out = json::array();
  *all_pass = true;
  bool png_written = false;
  for (const sw::View& v : swbench::phantom_views(128)) {
    vp.render(v, 1.0);
    std::vector<uint8_t> vp8 = vp.rgb8();
    swbench::ViewCheck vc = swbench::check_phantom_image(v, spacing, vp8);
    sw::Image ours_img = ours.render(v, sw::RenderOptions{});
    std::vector<uint8_t> ours8 = swbench::premultiplied_rgb8(ours_img);
    swbench::ViewCheck oc = swbench::check_phantom_image(v, spacing, ours8);
    double rmse = swbench::rmse_rgb8(ours8, vp8);
    std::printf("self-check volpack %s\n", vc.summary().c_str());
    std::printf("self-check ours    %s\n", oc.summary().c_str());
    std::printf("self-check rmse(ours, volpack) az=%g el=%g: %.2f\n", v.azimuth, v.elevation, rmse);
    *all_pass = *all_pass && vc.pass && oc.pass;
    if (!png_written && !png_path.empty()) {
      swbench::write_side_by_side(ours_img, vp.image(), png_path);
      png_written = true;
    }
    auto marker_json = [](const swbench::ViewCheck& c) {
      json m = json::array();
      for (const auto& k : c.markers)
        m.push_back({{"marker", k.name}, {"expect_visible", k.expect_visible}, {"want", {k.want_c, k.want_r}},
                     {"got", {k.got_c, k.got_r}}, {"pixels", k.pixels}, {"ok", k.ok}});
      return m;
    };
    out.push_back({{"spacing", {spacing.x, spacing.y, spacing.z}}, {"azimuth", v.azimuth}, {"elevation", v.elevation},
                   {"volpack_pass", vc.pass},
                   {"ours_pass", oc.pass}, {"rmse", rmse}, {"volpack", marker_json(vc)}, {"ours", marker_json(oc)}});
  }
  std::printf("self-check spacing %g,%g,%g: %s\n\n", spacing.x, spacing.y, spacing.z, *all_pass ? "PASS" : "FAIL");
  return out;
}

// Memory of each renderer, built from scratch in a child process.
json memory_report(std::shared_ptr<const sw::Volume> vol, const sw::TransferFunction& tf, double min_opacity,
                   const char* label) {
  swbench::ChildMemory ours = swbench::measure_in_child([&](std::vector<double>&) -> std::shared_ptr<void> {
    auto r = std::make_shared<sw::Renderer>(vol);
    r->set_transfer_function(tf);
    sw::RenderOptions opt;
    opt.min_opacity = static_cast<float>(min_opacity);
    for (const sw::View& v : axis_views(256)) r->render(v, opt);  // classification + all three encodings
    return r;
  });
  swbench::ChildMemory vpm = swbench::measure_in_child([&](std::vector<double>& values) -> std::shared_ptr<void> {
    auto vp = std::make_shared<swbench::VolpackRenderer>(*vol, tf, min_opacity);
    for (const sw::View& v : axis_views(256)) vp->render(v, 1.0);
    for (long b : vp->setup_stats().rle_bytes) values.push_back(static_cast<double>(b));
    return vp;
  });
  auto mb = [](long bytes) { return bytes / 1048576.0; };
  long vp_rle = 0;
  for (double b : vpm.values) vp_rle += static_cast<long>(b);
  std::printf("memory minop=%s: ours peak %.1f MB retained %.1f MB%s | volpack peak %.1f MB retained %.1f MB "
              "(classified copies %.1f MB)%s\n",
              label, mb(ours.peak_bytes()), mb(ours.retained_bytes()), ours.ok ? "" : (" ERROR " + ours.error).c_str(),
              mb(vpm.peak_bytes()), mb(vpm.retained_bytes()), mb(vp_rle),
              vpm.ok ? "" : (" ERROR " + vpm.error).c_str());
  auto side = [](const swbench::ChildMemory& m) {
    return json{{"ok", m.ok},
                {"error", m.error},
                {"peak_bytes", m.peak_bytes()},
                {"retained_bytes", m.retained_bytes()},
                {"rss_start_kb", m.rss_start_kb},
                {"hwm_kb", m.hwm_kb},
                {"rss_end_kb", m.rss_end_kb}};
  };
  json j = {{"min_opacity", min_opacity}, {"ours", side(ours)}, {"volpack", side(vpm)}};
  if (vpm.values.size() == 3) j["volpack"]["classified_bytes"] = {vpm.values[0], vpm.values[1], vpm.values[2]};
  return j;
}

// One (data set, size, ert, min opacity) orbit.
json run_orbit(const Settings& s, const OrbitPath& path, const std::string& dataset, sw::Renderer& ours,
               swbench::VolpackRenderer& vp, int size, double ert, double min_opacity, const char* minop_label,
               const std::string& png_path) {
  sw::RenderOptions opt;
  opt.ert_threshold = static_cast<float>(ert);
  opt.min_opacity = static_cast<float>(min_opacity);
  std::vector<sw::View> orbit(path.views);
  for (int i = 0; i < path.views; ++i) {
    orbit[i].azimuth = 360.0 * i / path.views;
    orbit[i].elevation = path.elevation;
    orbit[i].width = orbit[i].height = size;
  }
  int compare = 0;  // orbit index nearest compare_az
  for (int i = 1; i < path.views; ++i)
    if (std::fabs(orbit[i].azimuth - s.compare_az) < std::fabs(orbit[compare].azimuth - s.compare_az)) compare = i;

  // Warm-up: every principal axis (our encodings are built on first use) and the first view.
  std::vector<sw::View> warm = axis_views(size);
  warm.push_back(orbit[0]);
  for (const sw::View& v : warm) {
    ours.render(v, opt);
    vp.render(v, ert);
  }

  std::printf("-- %s size=%d ert=%s minop=%s\n", dataset.c_str(), size, ert >= 1 ? "off(1.0)" : std::to_string(ert).substr(0, 4).c_str(),
              minop_label);
  json per_view = json::array();
  std::vector<double> t_ours, t_vp, t_vp_shade, ratios, ratios_shade;
  int axis_mismatch = 0;  // views where the two picked different principal axes
  double rmse = -1;
  uint64_t image_hash = 14695981039346656037ull;  // FNV-1a over our images' floats, view by view
  for (int i = 0; i < path.views; ++i) {
    const sw::View& v = orbit[i];
    std::vector<double> to, tc, tw, tv, ts;
    sw::RenderStats st;
    sw::Image ours_img;
    for (int r = 0; r < s.repeats; ++r) {
      auto t0 = std::chrono::steady_clock::now();
      ours_img = ours.render(v, opt, &st);
      to.push_back(ms_since(t0));
      tc.push_back(st.composite_ms);
      tw.push_back(st.warp_ms);
    }
    vp.set_view(v, ert);
    for (int r = 0; r < s.repeats; ++r) {
      auto t0 = std::chrono::steady_clock::now();
      vp.shade();
      ts.push_back(ms_since(t0));
      t0 = std::chrono::steady_clock::now();
      vp.render();
      tv.push_back(ms_since(t0));
    }
    const unsigned char* bytes = reinterpret_cast<const unsigned char*>(ours_img.rgba.data());
    for (size_t b = 0; b < ours_img.rgba.size() * sizeof(float); ++b) image_hash = (image_hash ^ bytes[b]) * 1099511628211ull;
    double mo = median(to), mv = median(tv), ms = median(ts);
    double ratio = mv > 0 ? mo / mv : 0, ratio_shade = mv + ms > 0 ? mo / (mv + ms) : 0;
    int vp_axis = vp.principal_axis();
    if (vp_axis != st.principal_axis) ++axis_mismatch;
    std::printf("view az=%5.1f ours=%7.2fms volpack=%7.2fms ratio=%5.2f  (volpack shade=%.2fms; axis ours %c vp %c)\n",
                v.azimuth, mo, mv, ratio, ms, kAxis[st.principal_axis], vp_axis >= 0 ? kAxis[vp_axis] : '?');
    t_ours.push_back(mo);
    t_vp.push_back(mv);
    t_vp_shade.push_back(ms);
    ratios.push_back(ratio);
    ratios_shade.push_back(ratio_shade);
    per_view.push_back({{"azimuth", v.azimuth},
                        {"ours_ms", mo},
                        {"ours_composite_ms", median(tc)},
                        {"ours_warp_ms", median(tw)},
                        {"volpack_ms", mv},
                        {"volpack_shade_ms", ms},
                        {"ratio", ratio},
                        {"ratio_with_shade", ratio_shade},
                        {"axis_ours", std::string(1, kAxis[st.principal_axis])},
                        {"axis_volpack", vp_axis >= 0 ? std::string(1, kAxis[vp_axis]) : "?"}});
    if (i == compare) {
      sw::Image vp_img = vp.image();
      rmse = swbench::rmse_rgb8(swbench::premultiplied_rgb8(ours_img), vp.rgb8());
      if (!png_path.empty()) {
        swbench::write_side_by_side(ours_img, vp_img, png_path);
        std::printf("   side-by-side (ours | volpack) az=%g -> %s\n", v.azimuth, png_path.c_str());
      }
    }
  }
  double med_o = median(t_ours), med_v = median(t_vp), med_r = median(ratios), med_rs = median(ratios_shade);
  std::printf("summary %s size=%d ert=%g minop=%s: median ours=%.2fms volpack=%.2fms (shade %.2fms) ratio=%.2f "
              "(with shade %.2f); rmse@az=%g %.2f; axis mismatches %d/%d; image hash %016llx\n\n",
              dataset.c_str(), size, ert, minop_label, med_o, med_v, median(t_vp_shade), med_r, med_rs,
              orbit[compare].azimuth, rmse, axis_mismatch, path.views, static_cast<unsigned long long>(image_hash));
  return {{"dataset", dataset},
          {"size", size},
          {"views_in_orbit", path.views},
          {"elevation", path.elevation},
          {"ert", ert},
          {"min_opacity", min_opacity},
          {"min_opacity_label", minop_label},
          {"median_ours_ms", med_o},
          {"median_volpack_ms", med_v},
          {"median_volpack_shade_ms", median(t_vp_shade)},
          {"median_ratio", med_r},
          {"median_ratio_with_shade", med_rs},
          {"rmse_rgb8", rmse},
          {"rmse_azimuth", orbit[compare].azimuth},
          {"axis_mismatches", axis_mismatch},
          {"ours_image_hash", [&] {  // the same images give the same hash: a change that must not move a pixel shows here
             char h[17];
             std::snprintf(h, sizeof h, "%016llx", static_cast<unsigned long long>(image_hash));
             return std::string(h);
           }()},
          {"views", per_view}};
}

// The named orbit `o`, both renderers built for it alone; nullptr json on a load error (printed).
json run_named_orbit(const Settings& s, const NamedOrbit& o) {
  const std::string path = (fs::path(s.data_dir) / (std::string(o.dataset) + ".json")).string();
  std::shared_ptr<const sw::Volume> vol;
  try {
    vol = std::make_shared<sw::Volume>(sw::load_volume(path));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s: %s\n", path.c_str(), e.what());
    return nullptr;
  }
  const sw::TransferFunction tf = o.transfer_function();
  std::printf("== orbit %s: %s (transfer function %s)\n", o.name, o.description, tf.name.c_str());
  sw::Renderer ours(vol);
  ours.set_transfer_function(tf);
  swbench::VolpackRenderer vp(*vol, tf, o.min_opacity);
  const std::string minop_text = std::to_string(o.min_opacity).substr(0, 4);
  json cfg = run_orbit(s, o.path, o.dataset, ours, vp, o.size, o.ert, o.min_opacity, minop_text.c_str(), "");
  cfg["orbit"] = o.name;
  cfg["description"] = o.description;
  cfg["transfer_function"] = sw::transfer_function_to_json(tf);
  return cfg;
}

}  // namespace

int main(int argc, char** argv) {
  const fs::path root = repo_root();
  Settings s;
  s.data_dir = (root / ".." / "shared" / "data").lexically_normal().string();
  s.json_path = (root / "results" / "bench" / "volpack.json").string();
  s.side_by_side = (root / "results" / "bench" / "volpack_side_by_side.png").string();
  std::string sizes = "256,512", datasets = "mrbrain,engine", orbits = "y36";
  bool self_check_only = false;

  CLI::App app{"bench_volpack: our shear-warp renderer against Lacroute's VolPack on an orbit (run under taskset -c 1)"};
  app.add_option("--data", s.data_dir, "directory with the volume JSON sidecars")->capture_default_str();
  app.add_option("--views", s.views, "orbit views (azimuth 0, 360/views, ...)")->capture_default_str()->check(
      CLI::Range(1, 3600));
  app.add_option("--elevation", s.elevation, "orbit elevation in degrees")->capture_default_str();
  app.add_option("--sizes", sizes, "comma-separated square image sizes")->capture_default_str();
  app.add_option("--datasets", datasets, "comma-separated data set names (files <data>/<name>.json)")
      ->capture_default_str();
  app.add_option("--ert", s.ert, "early-termination threshold run besides off (1.0)")->capture_default_str()->check(
      CLI::Range(0.0, 1.0));
  app.add_option("--min-opacity", s.min_opacity, "min voxel opacity run (both renderers) besides exact (0)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--repeats", s.repeats, "renders per frame and renderer (median reported)")->capture_default_str()->check(
      CLI::Range(1, 100));
  app.add_option("--compare-az", s.compare_az, "azimuth of the view for RMSE and the PNG")->capture_default_str();
  app.add_option("--json", s.json_path, "results file")->capture_default_str();
  app.add_option("--side-by-side", s.side_by_side, "PNG (ours | VolPack); _<dataset> is appended")
      ->capture_default_str();
  std::string orbit_names;  // "y36, ..." for the help text
  for (const NamedOrbit& o : kNamedOrbits) orbit_names += std::string(orbit_names.empty() ? "" : ", ") + o.name;
  app.add_option("--orbit", orbits,
                 "comma-separated named configurations run after the data sets (" + orbit_names + "), or none")
      ->capture_default_str();
  app.add_flag("--no-memory", [&s](int64_t) { s.memory = false; }, "skip the child-process memory measurement");
  app.add_flag("--self-check-only", self_check_only, "run the phantom self-check and stop");
  CLI11_PARSE(app, argc, argv);

  s.sizes.clear();
  for (const std::string& t : split_list(sizes)) s.sizes.push_back(std::stoi(t));
  s.datasets = split_list(datasets);
  s.orbits = orbits == "none" ? std::vector<std::string>{} : split_list(orbits);
  std::vector<const NamedOrbit*> named;  // s.orbits, checked
  for (const std::string& n : s.orbits) {
    const NamedOrbit* found = nullptr;
    for (const NamedOrbit& o : kNamedOrbits)
      if (n == o.name) found = &o;
    if (!found) {
      std::fprintf(stderr, "--orbit: unknown configuration '%s' (known: %s, none)\n", n.c_str(), orbit_names.c_str());
      return 1;
    }
    named.push_back(found);
  }

  cpu_set_t cpus;
  CPU_ZERO(&cpus);
  int ncpu = sched_getaffinity(0, sizeof cpus, &cpus) == 0 ? CPU_COUNT(&cpus) : -1;
  std::printf("bench_volpack: %d view orbit (azimuth step %g, elevation %g), sizes %s, data sets %s, repeats %d, "
              "allowed cpus %d%s\n",
              s.views, 360.0 / s.views, s.elevation, sizes.c_str(), datasets.c_str(), s.repeats, ncpu,
              ncpu == 1 ? "" : " (run under taskset -c 1 for one core)");
  std::printf("timed: ours = Renderer::render; volpack = vpRenderClassifiedVolume (shade = vpShadeTable, apart)\n\n");

  json results;
  results["settings"] = {{"views", s.views},         {"elevation", s.elevation},   {"sizes", s.sizes},
                         {"datasets", s.datasets},   {"ert", s.ert},               {"min_opacity", s.min_opacity},
                         {"repeats", s.repeats},     {"allowed_cpus", ncpu},       {"data", s.data_dir},
                         {"named_orbits", s.orbits},
                         {"orbit", "azimuth 360*i/views, i = 0..views-1, at the elevation; zoom 1, square images"}};
  bool pass = true;
  results["self_check"] = json::array();
  try {
    // Isotropic, and anisotropic (VolPack then uses one context per principal axis).
    for (sw::Vec3 spacing : {sw::Vec3{1, 1, 1}, sw::Vec3{1, 1.5, 2}}) {
      bool ok = false;
      json checks = self_check(spacing, spacing.z == 1 ? tagged_path(s.side_by_side, "phantom") : "", &ok);
      for (json& c : checks) results["self_check"].push_back(c);
      pass = pass && ok;
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "self-check failed to run: %s\n", e.what());
    return 1;
  }
  results["self_check_pass"] = pass;
  if (self_check_only) return pass ? 0 : 1;

  results["datasets"] = json::array();
  for (const std::string& ds : s.datasets) {
    const std::string path = (fs::path(s.data_dir) / (ds + ".json")).string();
    auto t0 = std::chrono::steady_clock::now();
    std::shared_ptr<const sw::Volume> vol;
    try {
      vol = std::make_shared<sw::Volume>(sw::load_volume(path));
    } catch (const std::exception& e) {
      std::fprintf(stderr, "%s: %s\n", path.c_str(), e.what());
      return 1;
    }
    const std::string preset_name = preset_for(ds);
    sw::TransferFunction tf = sw::preset(preset_name);
    std::printf("== %s: %dx%dx%d %s spacing %g,%g,%g range [%g, %g], preset %s (%s, %s), loaded in %.0f ms\n",
                ds.c_str(), vol->dims[0], vol->dims[1], vol->dims[2], sw::scalar_name(vol->dtype), vol->spacing.x,
                vol->spacing.y, vol->spacing.z, vol->value_range[0], vol->value_range[1], preset_name.c_str(),
                tf.shading.enabled ? "shaded" : "unshaded", tf.is_grey() ? "grey" : "rgb", ms_since(t0));
    if (vol->spacing.x != vol->spacing.y || vol->spacing.y != vol->spacing.z)
      std::printf("   note: anisotropic spacing; VolPack gets one context per principal axis (opacity pre-corrected "
                  "for that axis' spacing, VP_AXIS_OVERRIDE = our axis), since its own correction counts slice "
                  "steps\n");
    json dj = {{"dataset", ds},
               {"preset", preset_name},
               {"dims", vol->dims},
               {"spacing", {vol->spacing.x, vol->spacing.y, vol->spacing.z}},
               {"shaded", tf.shading.enabled},
               {"grey", tf.is_grey()},
               {"memory", json::array()},
               {"configs", json::array()}};

    struct MinOp {
      double value;       // min voxel opacity for both renderers
      const char* label;  // how the output names it
    };
    const std::string minop_text = std::to_string(s.min_opacity).substr(0, 4);
    const MinOp minops[2] = {{0.0, "exact(0)"}, {s.min_opacity, minop_text.c_str()}};
    sw::Renderer ours(vol);
    ours.set_transfer_function(tf);
    bool png_done = false;
    for (const MinOp& m : minops) {
      auto tc = std::chrono::steady_clock::now();
      std::unique_ptr<swbench::VolpackRenderer> vpp;
      try {
        vpp = std::make_unique<swbench::VolpackRenderer>(*vol, tf, m.value);
      } catch (const swbench::EmptyClassification& e) {
        std::printf("   minop=%s skipped for both renderers: %s\n\n", m.label, e.what());
        dj["configs"].push_back({{"dataset", ds}, {"min_opacity", m.value}, {"min_opacity_label", m.label},
                                 {"skipped", e.what()}});
        continue;
      }
      swbench::VolpackRenderer& vp = *vpp;
      if (s.memory) dj["memory"].push_back(memory_report(vol, tf, m.value, m.label));
      const auto& vs = vp.setup_stats();
      std::printf("   volpack minop=%s: quantize+normals %.0f ms, vpClassifyVolume %.0f ms, classified copies x %.1f "
                  "y %.1f z %.1f MB (total %.0f ms)\n",
                  m.label, vs.quantize_ms, vs.classify_ms, vs.rle_bytes[0] / 1048576.0, vs.rle_bytes[1] / 1048576.0,
                  vs.rle_bytes[2] / 1048576.0, ms_since(tc));
      for (int size : s.sizes)
        for (double ert : {1.0, s.ert}) {
          std::string png = png_done ? "" : tagged_path(s.side_by_side, ds);
          json cfg = run_orbit(s, OrbitPath{s.views, s.elevation}, ds, ours, vp, size, ert, m.value, m.label, png);
          cfg["volpack_classify_ms"] = vs.classify_ms;
          cfg["volpack_classified_bytes"] = vs.rle_bytes;
          dj["configs"].push_back(cfg);
          png_done = true;
        }
    }
    results["datasets"].push_back(dj);
  }

  results["orbits"] = json::array();
  for (const NamedOrbit* o : named) {
    json cfg = run_named_orbit(s, *o);
    if (cfg.is_null()) return 1;
    results["orbits"].push_back(cfg);
  }

  fs::path jp(s.json_path);
  if (jp.has_parent_path()) fs::create_directories(jp.parent_path());
  std::ofstream(s.json_path) << results.dump(2) << "\n";
  std::printf("wrote %s\n", s.json_path.c_str());
  return pass ? 0 : 2;
}
