// bench_warp.cpp: the final 2D warp (render/warp.h) alone, on real intermediate images.
//
// For each data set (its bench_volpack preset), image size and view of an orbit
// (azimuth 360*i/views at --elevation, ERT --ert), the intermediate image is
// composited once (one module holding the whole volume: the serial renderer's
// image), then timed, median of --repeats each:
//   warp         warp_intermediate into a final image kept across frames (the kernel);
//   alloc+warp   a fresh final image, then the warp: what Renderer::render's warp_ms times;
//   spans+rgba8  warp_owned_spans + rgba8_from_pixels on the spans (the pool's 8-bit reply path);
//   to_rgba8     the whole float image to 8 bits.
// It prints ms per frame, ns per output pixel and per output pixel whose sample point
// lies in the intermediate window (the pixels the warp computes), and an FNV-1a hash of the warped
// floats and of the span stream per (data set, size): two builds that warp alike
// print the same hashes. JSON goes to --json (default results/bench/warp.json).
// Run on one core: taskset -c 1 build/bin/bench_warp.
#include "bench_datasets.h"
#include "bench_paths.h"

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/volume_io.h"
#include "mpi/parallel_scene.h"
#include "render/image.h"
#include "render/warp.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : (v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]));
}

uint64_t fnv1a(const void* data, size_t n, uint64_t h = 1469598103934665603ull) {
  const auto* p = static_cast<const uint8_t*>(data);
  for (size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 1099511628211ull;
  return h;
}

// Times f() `repeats` times; the median in ms.
template <class F>
double time_median(int repeats, F&& f) {
  std::vector<double> t;
  for (int r = 0; r < repeats; ++r) {
    auto t0 = std::chrono::steady_clock::now();
    f();
    t.push_back(ms_since(t0));
  }
  return median(t);
}

}  // namespace

int main(int argc, char** argv) {
  const fs::path root = sw::bench::repo_root();
  std::string data_dir = (root / ".." / "shared" / "data").lexically_normal().string();
  std::string json_path = (root / "results" / "bench" / "warp.json").string();
  std::vector<std::string> datasets{"cthead", "mrbrain", "engine"};
  std::vector<int> sizes{256, 512};
  int views = 12, repeats = 15;
  double elevation = 20, ert = 0.95;
  CLI::App app{"bench_warp: the final 2D warp alone on real intermediate images (run under taskset -c 1)"};
  app.add_option("--data", data_dir, "directory with the volume JSON sidecars")->capture_default_str();
  app.add_option("--datasets", datasets, "comma-separated data set names")->delimiter(',')->capture_default_str();
  app.add_option("--sizes", sizes, "comma-separated square image sizes")->delimiter(',')->capture_default_str();
  app.add_option("--views", views, "orbit views")->capture_default_str()->check(CLI::Range(1, 3600));
  app.add_option("--elevation", elevation, "orbit elevation in degrees")->capture_default_str();
  app.add_option("--ert", ert, "early-termination threshold of the compositing")->capture_default_str()->check(
      CLI::Range(0.0, 1.0));
  app.add_option("--repeats", repeats, "timed runs per view and stage (median)")->capture_default_str()->check(
      CLI::Range(1, 1000));
  app.add_option("--json", json_path, "results file")->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  json results;
  results["settings"] = {{"views", views}, {"elevation", elevation}, {"ert", ert}, {"repeats", repeats},
                         {"datasets", datasets}, {"sizes", sizes}};
  results["rows"] = json::array();
  std::printf("%-8s %4s %9s %8s %9s %11s %12s %10s  %-16s %-16s\n", "dataset", "size", "warp_ms", "ns/px",
              "ns/in_px", "alloc+warp",
              "spans+rgba8", "to_rgba8", "hash(warp)", "hash(spans)");
  for (const std::string& ds : datasets) {
    auto vol = std::make_shared<const sw::Volume>(sw::load_volume((fs::path(data_dir) / (ds + ".json")).string()));
    sw::test::Scene scene(vol, sw::preset(sw::bench::preset_for(ds)));
    for (const int size : sizes) {
      std::vector<double> t_warp, t_alloc, t_spans, t_rgba8;
      double window_px = 0;  // final pixels whose sample point lies in the intermediate window, summed over views
      uint64_t h_warp = 1469598103934665603ull, h_spans = h_warp;
      sw::ModuleRenderer mr;
      sw::IntermediateImage inter;
      sw::Image img(size, size);
      std::vector<uint8_t> spans, rgba8(size_t(size) * size * 4), spans8;
      for (int i = 0; i < views; ++i) {
        sw::View v;
        v.azimuth = 360.0 * i / views;
        v.elevation = elevation;
        v.width = v.height = size;
        const sw::test::Frame fr = sw::test::make_frame(scene, v, "slice", 1);
        sw::ModuleRenderOptions mo;
        mo.ert_threshold = static_cast<float>(ert);
        mo.shading = scene.shaded;
        mr.render(fr.f, fr.partition, 0, scene.voxels(), scene.table, 1, fr.tables, mo, inter);
        const sw::WarpOwnership all{};
        const sw::Affine2 ifi = fr.f.image_from_intermediate.inverse();
        for (int r = 0; r < size; ++r)
          for (int c = 0; c < size; ++c) {
            double u, x;
            sw::intermediate_coords(ifi, c, r, &u, &x);
            window_px += u >= inter.u0 && u < inter.u0 + inter.width && x >= inter.v0 && x < inter.v0 + inter.height;
          }
        std::fill(img.rgba.begin(), img.rgba.end(), 0.0f);
        sw::warp_intermediate(inter, fr.f, all, img);
        h_warp = fnv1a(img.rgba.data(), img.rgba.size() * sizeof(float), h_warp);
        t_warp.push_back(time_median(repeats, [&] { sw::warp_intermediate(inter, fr.f, all, img); }));
        t_alloc.push_back(time_median(repeats, [&] {
          sw::Image out(size, size);
          sw::warp_intermediate(inter, fr.f, all, out);
          asm volatile("" : : "r"(out.rgba.data()) : "memory");
        }));
        auto spans_rgba8 = [&] {
          spans.clear();
          sw::warp_owned_spans(inter, fr.f, all, size, size, 0, size, &spans);
          spans8.resize(spans.size());
          size_t at = 0;  // each span's pixels converted in place of its floats (one byte per float)
          while (at < spans.size()) {
            sw::WarpSpan s;
            std::memcpy(&s, spans.data() + at, sizeof s);
            at += sizeof s;
            const size_t n = size_t(s.c1 - s.c0);
            sw::rgba8_from_pixels(reinterpret_cast<const float*>(spans.data() + at), n, nullptr, spans8.data() + at);
            at += n * 4 * sizeof(float);
          }
        };
        spans_rgba8();
        h_spans = fnv1a(spans.data(), spans.size(), h_spans);
        t_spans.push_back(time_median(repeats, spans_rgba8));
        t_rgba8.push_back(time_median(repeats, [&] { sw::to_rgba8(img, rgba8.data()); }));
      }
      const double px = double(size) * size, in_px = window_px / views;
      const double mw = median(t_warp), ma = median(t_alloc), ms = median(t_spans), mr8 = median(t_rgba8);
      char hw[17], hs[17];
      std::snprintf(hw, sizeof hw, "%016llx", static_cast<unsigned long long>(h_warp));
      std::snprintf(hs, sizeof hs, "%016llx", static_cast<unsigned long long>(h_spans));
      std::printf("%-8s %4d %9.3f %8.2f %9.2f %11.3f %12.3f %10.3f  %s %s\n", ds.c_str(), size, mw, mw * 1e6 / px,
                  mw * 1e6 / in_px, ma, ms, mr8, hw, hs);
      std::fflush(stdout);
      results["rows"].push_back({{"dataset", ds},
                                 {"preset", sw::bench::preset_for(ds)},
                                 {"size", size},
                                 {"warp_ms", mw},
                                 {"warp_ns_per_pixel", mw * 1e6 / px},
                                 {"window_pixels", in_px},
                                 {"warp_ns_per_window_pixel", mw * 1e6 / in_px},
                                 {"alloc_warp_ms", ma},
                                 {"spans_rgba8_ms", ms},
                                 {"to_rgba8_ms", mr8},
                                 {"warp_ms_per_view", t_warp},
                                 {"hash_warp", hw},
                                 {"hash_spans", hs}});
    }
  }
  if (!json_path.empty()) {
    fs::create_directories(fs::path(json_path).parent_path());
    std::ofstream(json_path) << results.dump(2) << "\n";
  }
  return 0;
}
