// bench_error_vs_time.cpp: image error against a high-quality reference versus frame time, for every
// rendering method and quality setting (serial shear-warp, its fast settings, the interactive mode, and
// the parallel engine on loopback ranks).
//
// Per data set and view, the reference (reference/reference_raycast.h: post-classified trilinear ray
// casting at a fine step, exact shading normals, no early termination) is computed once; each
// configuration is then rendered, timed (median of --repeats) and compared with it:
//   RMSE and max abs error of the premultiplied RGB (the image over black), on the 0..255 scale,
//   unrounded (floats clamped to [0, 1] times 255), pooled over every pixel of every view.
// Time: serial = composite + warp of Renderer::render (per-view tables included, cached
// classification and run-length encodings: a warm-up render per view builds them);
// interactive = half-size composite + warp + the bilinear upsampling; engine = the reply's
// timings_ms.total (rank 0's wall time of the request, encoding of the float image included);
// raycast = the reference ray caster itself at coarser steps, on one thread.
// Writes --json (results/error_vs_time.json); scripts/error_vs_time.py plots it.
#include "bench_paths.h"
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <optional>
#include <fstream>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "comm/loopback_comm.h"
#include "engine/engine.h"
#include "io/image_io.h"
#include "reference/image_error.h"
#include "reference/reference_raycast.h"
#include "render/renderer.h"
#include "io/volume_io.h"
#include "render/classification.h"
#include "render/interpolated_slices.h"
#include "render/warp.h"
#include "render/rle.h"
#include "render/slice_compositing.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

using sw::bench::repo_root;

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  size_t at = 0;
  while (at <= s.size()) {
    size_t comma = s.find(',', at);
    if (comma == std::string::npos) comma = s.size();
    if (comma > at) out.push_back(s.substr(at, comma - at));
    at = comma + 1;
  }
  return out;
}

std::string preset_for(const std::string& dataset) {
  static const std::map<std::string, std::string> presets = {
      {"mrbrain", "mr-brain"}, {"engine", "engine"}, {"cthead", "ct-bone"}, {"aneurism", "aneurism-vessels"}};
  auto it = presets.find(dataset);
  return it == presets.end() ? "linear-grey" : it->second;
}

// The error metric is reference/image_error.h (docs/quality.md), pooled over views by add().
using ErrorSum = sw::ImageError;

// Bilinear upsampling of a (w/2 x h/2)-style image to w x h, pixel centres aligned, clamped at the edges.
sw::Image upsample_bilinear(const sw::Image& src, int w, int h) {
  sw::Image out(w, h);
  const double sx = double(src.width) / w, sy = double(src.height) / h;
  for (int r = 0; r < h; ++r) {
    const double y = std::clamp((r + 0.5) * sy - 0.5, 0.0, double(src.height - 1));
    const int y0 = std::min(static_cast<int>(y), src.height - 1), y1 = std::min(y0 + 1, src.height - 1);
    const float fy = static_cast<float>(y - y0);
    for (int c = 0; c < w; ++c) {
      const double x = std::clamp((c + 0.5) * sx - 0.5, 0.0, double(src.width - 1));
      const int x0 = std::min(static_cast<int>(x), src.width - 1), x1 = std::min(x0 + 1, src.width - 1);
      const float fx = static_cast<float>(x - x0);
      const float *a = src.pixel(x0, y0), *b = src.pixel(x1, y0), *cc = src.pixel(x0, y1), *d = src.pixel(x1, y1);
      float* o = out.pixel(c, r);
      for (int ch = 0; ch < 4; ++ch)
        o[ch] = (1 - fy) * ((1 - fx) * a[ch] + fx * b[ch]) + fy * ((1 - fx) * cc[ch] + fx * d[ch]);
    }
  }
  return out;
}

// The engine's "float" payload (straight alpha) back to a premultiplied Image.
sw::Image from_float_payload(const std::vector<unsigned char>& bytes, int w, int h) {
  sw::Image img(w, h);
  const float* f = reinterpret_cast<const float*>(bytes.data());
  const size_t n = std::min(img.rgba.size(), bytes.size() / sizeof(float));
  for (size_t p = 0; p + 3 < n; p += 4) {
    const float a = f[p + 3];
    for (int c = 0; c < 3; ++c) img.rgba[p + c] = f[p + c] * a;
    img.rgba[p + 3] = a;
  }
  return img;
}

double max_abs_diff_255(const sw::Image& a, const sw::Image& b) {
  double m = 0;
  for (size_t p = 0; p < a.rgba.size(); p += 4)
    for (int c = 0; c < 3; ++c)
      m = std::max(m, std::fabs(double(std::clamp(a.rgba[p + c], 0.0f, 1.0f)) - std::clamp(b.rgba[p + c], 0.0f, 1.0f)) *
                          255.0);
  return m;
}

struct Settings {
  std::string data_dir;
  std::vector<std::string> datasets{"mrbrain", "engine", "cthead"};
  int size = 256;
  int repeats = 9;          // serial renders per view and configuration (median)
  int engine_repeats = 5;   // engine renders per view and configuration (median)
  int ranks = 4;            // loopback ranks of the engine
  double step = 0.25;       // reference step, smallest spacings
  int threads = 0;          // reference threads (0 = all)
  bool engine = true;       // run the engine configurations
  bool verbose = false;     // per-view engine times
  std::string dump_dir;     // when set: PNGs of the reference and the exact serial image per view (over black)
  std::string json_path;
  std::string tf;           // --diagnose only: transfer function (preset or JSON file) instead of the data set's preset
  bool hybrid_only = false;  // --diagnose-hybrid: --diagnose-post's slice_samples 2 hybrid emulations only
  bool min_time = false;          // --min-time: a view's time is its fastest repeat, not the median (A/B on a busy host)
  bool error_classes = false;     // --error-classes: each serial row's squared error split by pixel class
  std::vector<std::string> rows;  // --rows: only the serial rows with these labels (an A/B; no JSON
                                  // unless --json is given)
};

struct ViewSpec {
  double azimuth, elevation;
};

// Six views over both sides and several principal axes.
// quality.slice_samples asked for in the interpolated-slice rows (capped by each data set's spacing).
constexpr int kSliceSamples = 2;

const std::vector<ViewSpec> kViews = {{15, 20}, {75, 20}, {135, 50}, {195, 20}, {255, -30}, {315, 60}};

struct ConfigResult {
  std::string name;          // label in the table and the plot
  std::string family;        // serial | interactive | engine | reference
  json params;               // what was set
  std::vector<double> ms;    // median time per view
  ErrorSum error;            // pooled over views
  std::vector<double> rmse_view;
  double voxels = 0;         // voxels composited (ray caster: samples classified), summed over views
  double vs_serial_max = -1; // engine: max |difference| to serial exact, 0..255 (-1 = not compared)
  bool skipped = false;
  std::string skip_reason;

  json to_json() const {
    json j = {{"name", name}, {"family", family}, {"params", params}, {"skipped", skipped}};
    if (skipped) {
      j["skip_reason"] = skip_reason;
      return j;
    }
    j["ms_median"] = median(ms);
    j["ms_per_view"] = ms;
    j["rmse"] = error.rmse();
    j["max_abs"] = error.max_abs;
    j["mean_signed"] = error.bias();
    j["rmse_per_view"] = rmse_view;
    j["voxels_composited"] = voxels;
    if (vs_serial_max >= 0) j["vs_serial_exact_max_abs"] = vs_serial_max;
    return j;
  }
};

sw::View make_view(const ViewSpec& s, int size) {
  sw::View v;
  v.azimuth = s.azimuth;
  v.elevation = s.elevation;
  v.width = v.height = size;
  return v;
}

void print_row(const ConfigResult& c) {
  if (c.skipped) {
    std::printf("  %-40s  skipped: %s\n", c.name.c_str(), c.skip_reason.c_str());
    return;
  }
  std::printf("  %-40s %9.2f %9.3f %9.2f %9.3g", c.name.c_str(), median(c.ms), c.error.rmse(), c.error.max_abs,
              c.voxels);
  if (c.vs_serial_max >= 0) std::printf("   %.2g", c.vs_serial_max);
  std::printf("\n");
  std::fflush(stdout);
}

// --error-classes: where a row's error sits. Each pixel by its alpha in the image (a) and the reference (r):
// "opaque" both at least 0.98 (the surface's shading and colour), "coverage" |a - r| above 0.02 (silhouettes,
// thin bone, the depth at which a ray turns opaque), "background" both below 0.02, "other" the rest
// (semi-transparent in both, alike).
const char* const kErrorClassNames[4] = {"opaque", "coverage", "background", "other"};
void add_error_classes(const sw::Image& img, const sw::Image& ref, double se[4], double n[4]) {
  for (size_t p = 0; p + 3 < ref.rgba.size(); p += 4) {
    const float a = std::clamp(img.rgba[p + 3], 0.0f, 1.0f), r = std::clamp(ref.rgba[p + 3], 0.0f, 1.0f);
    const int k = a >= 0.98f && r >= 0.98f ? 0 : std::fabs(a - r) > 0.02f ? 1 : a < 0.02f && r < 0.02f ? 2 : 3;
    for (int c = 0; c < 3; ++c) {
      const double d =
          255.0 * (double(std::clamp(img.rgba[p + c], 0.0f, 1.0f)) - double(std::clamp(ref.rgba[p + c], 0.0f, 1.0f)));
      se[k] += d * d;
    }
    n[k] += 1;
  }
}

json run_dataset(const Settings& s, const std::string& name) {
  const std::string path = (fs::path(s.data_dir) / (name + ".json")).string();
  auto t_load = Clock::now();
  auto vol = std::make_shared<sw::Volume>(sw::load_volume(path));
  const double load_ms = ms_since(t_load);
  const std::string preset_name = preset_for(name);
  const sw::TransferFunction tf = sw::preset(preset_name);
  std::printf("\n== %s (%dx%dx%d, spacing %g,%g,%g), preset %s, %dx%d, %zu views (load %.0f ms)\n", name.c_str(),
              vol->dims[0], vol->dims[1], vol->dims[2], vol->spacing.x, vol->spacing.y, vol->spacing.z,
              preset_name.c_str(), s.size, s.size, kViews.size(), load_ms);

  // Reference, once per view.
  sw::ReferenceRaycaster rc(vol, tf);
  sw::ReferenceOptions ro;
  ro.step = s.step;
  ro.threads = s.threads;
  std::vector<sw::Image> refs;
  std::vector<double> ref_ms;
  uint64_t ref_samples = 0;
  for (const ViewSpec& vs : kViews) {
    sw::ReferenceStats st;
    refs.push_back(rc.render(make_view(vs, s.size), ro, &st));
    ref_ms.push_back(st.ms);
    ref_samples += st.samples;
    std::printf("  reference az %g el %g: %.0f ms, %.3g rays, %.3g steps, %.3g classified\n", vs.azimuth,
                vs.elevation, st.ms, double(st.rays), double(st.steps), double(st.samples));
  }
  // How converged is the reference? The first view again at half the step.
  sw::ReferenceOptions fine = ro;
  fine.step = s.step / 2;
  ErrorSum ref_self;
  ref_self.add(refs[0], rc.render(make_view(kViews[0], s.size), fine));
  std::printf("  reference: step %.3g, median %.0f ms/view (%d threads), %.3g samples/view; vs step %.3g: RMSE %.3f, "
              "max %.2f\n",
              s.step, median(ref_ms), s.threads, double(ref_samples) / kViews.size(), fine.step, ref_self.rmse(),
              ref_self.max_abs);
  std::printf("  %-40s %9s %9s %9s %9s   %s\n", "config", "ms", "RMSE", "max", "voxels", "vs serial exact (max)");

  // Serial shear-warp over the quality grid, and the interactive mode. The configurations are
  // interleaved (every repeat round renders each once), so a burst of load from elsewhere on the
  // machine hits them all alike; one Renderer per min_opacity keeps each one's cached encodings.
  struct SerialConfig {
    ConfigResult result;
    sw::RenderOptions opt;
    int renderer = 0;    // index into renderers (by min_opacity)
    bool half = false;   // interactive: half size, upsampled
    std::vector<double> t;
    sw::Image img;
    double class_se[4] = {}, class_n[4] = {};  // --error-classes: squared error and pixels by class
  };
  const std::vector<double> min_ops = {0.0, 0.01, 0.05};
  std::vector<std::unique_ptr<sw::Renderer>> renderers;
  for (size_t k = 0; k < min_ops.size(); ++k) {
    renderers.push_back(std::make_unique<sw::Renderer>(vol));
    renderers.back()->set_transfer_function(tf);
  }
  renderers.push_back(std::make_unique<sw::Renderer>(vol));  // the post-classified rows' (min_opacity 0)
  renderers.back()->set_transfer_function(tf);
  std::vector<SerialConfig> serial;
  for (size_t k = 0; k < min_ops.size(); ++k)
    for (double ert : {1.0, 0.99, 0.95, 0.9, 0.8}) {
      SerialConfig sc;
      char label[96];
      std::snprintf(label, sizeof label, "serial ert=%g minop=%g", ert, min_ops[k]);
      sc.result.name = label;
      sc.result.family = "serial";
      sc.result.params = {{"ert", ert}, {"min_opacity", min_ops[k]}};
      sc.opt.ert_threshold = static_cast<float>(ert);
      sc.opt.min_opacity = static_cast<float>(min_ops[k]);
      sc.renderer = static_cast<int>(k);
      serial.push_back(std::move(sc));
    }
  // Interpolated slices along the coarsest axis (quality.slice_samples, render/interpolated_slices.h):
  // exact, and with early termination at 0.99 and 0.95; capped by the spacing (2 on 1:1:2 data, 1 on isotropic).
  // Post-classification (render/post_classification.h): with the interpolated slices at ERT 1, 0.99, 0.95 and
  // 0.9, and on the voxel slices alone (exact); on a Renderer of its own, which keeps its own encodings.
  struct SliceRow {
    double ert;
    int requested;
    bool post;
  };
  for (const SliceRow& row : std::vector<SliceRow>{{1.0, kSliceSamples, false},
                                                   {0.99, kSliceSamples, false},
                                                   {0.95, kSliceSamples, false},
                                                   {1.0, kSliceSamples, true},
                                                   {0.99, kSliceSamples, true},
                                                   {0.95, kSliceSamples, true},
                                                   {0.9, kSliceSamples, true},
                                                   {1.0, 1, true}}) {
    SerialConfig sc;
    const int samples = sw::effective_slice_samples(vol->spacing, row.requested);
    char label[96];
    std::snprintf(label, sizeof label, "serial ert=%g minop=0 slice_samples=%d%s", row.ert, samples,
                  row.post ? " post" : "");
    sc.result.name = label;
    sc.result.family = "serial";
    sc.result.params = {{"ert", row.ert}, {"min_opacity", 0.0}, {"slice_samples", samples}};
    sc.opt.ert_threshold = static_cast<float>(row.ert);
    sc.opt.slice_samples = samples;
    if (row.post) {
      sc.result.params["classification"] = "post";
      sc.opt.classification = sw::Classification::post;
      sc.renderer = static_cast<int>(min_ops.size());
    }
    serial.push_back(std::move(sc));
  }
  // Interactive: half size (same zoom, so the same field of view), upsampled bilinearly; exact,
  // and with the web server's relaxed ERT (0.95).
  for (double ert : {1.0, 0.95}) {
    SerialConfig sc;
    sc.result.name = ert == 1.0 ? "interactive 1/2 size" : "interactive 1/2 size ert=0.95";
    sc.result.family = "interactive";
    sc.result.params = {{"scale", 0.5}, {"ert", ert}, {"min_opacity", 0.0}, {"upsample", "bilinear"}};
    sc.opt.ert_threshold = static_cast<float>(ert);
    sc.half = true;
    serial.push_back(std::move(sc));
  }
  if (!s.rows.empty())  // --rows: the rows asked for (interleaved as ever), and nothing else
    serial.erase(std::remove_if(serial.begin(), serial.end(),
                                [&](const SerialConfig& sc) {
                                  return std::none_of(s.rows.begin(), s.rows.end(), [&](const std::string& r) {
                                    return sc.result.name == r;
                                  });
                                }),
                 serial.end());
  std::vector<sw::Image> serial_exact(kViews.size()), serial_slices(kViews.size()), serial_post(kViews.size());
  for (size_t v = 0; v < kViews.size(); ++v) {
    const sw::View full = make_view(kViews[v], s.size), half = make_view(kViews[v], s.size / 2);
    for (SerialConfig& sc : serial) {  // warm-up: encodings for this axis and threshold
      renderers[sc.renderer]->render(sc.half ? half : full, sc.opt);
      sc.t.clear();
    }
    for (int q = 0; q < s.repeats; ++q)
      for (SerialConfig& sc : serial) {
        sw::RenderStats st;
        sc.img = renderers[sc.renderer]->render(sc.half ? half : full, sc.opt, &st);
        double ms = st.composite_ms + st.warp_ms;
        if (sc.half) {
          auto t0 = Clock::now();
          sc.img = upsample_bilinear(sc.img, s.size, s.size);
          ms += ms_since(t0);
        }
        sc.t.push_back(ms);
        if (q == 0) sc.result.voxels += double(st.voxels_composited);
      }
    for (SerialConfig& sc : serial) {
      ConfigResult& c = sc.result;
      c.ms.push_back(s.min_time ? *std::min_element(sc.t.begin(), sc.t.end()) : median(sc.t));
      ErrorSum e;
      e.add(sc.img, refs[v]);
      c.rmse_view.push_back(e.rmse());
      c.error.add(sc.img, refs[v]);
      if (s.error_classes) add_error_classes(sc.img, refs[v], sc.class_se, sc.class_n);
      if (!sc.half && sc.opt.ert_threshold == 1.0f && sc.opt.min_opacity == 0.0f) {
        const bool post = sc.opt.classification == sw::Classification::post;
        if (sc.opt.slice_samples == 1 && !post) serial_exact[v] = sc.img;
        else if (!post) serial_slices[v] = sc.img;
        else if (sc.opt.slice_samples > 1 || serial_post[v].rgba.empty()) serial_post[v] = sc.img;
      }
    }
  }
  if (!s.dump_dir.empty()) {
    fs::create_directories(s.dump_dir);
    for (size_t v = 0; v < kViews.size(); ++v) {
      sw::Image a = refs[v], b = serial_exact[v];
      sw::composite_over_background(a, {0, 0, 0});
      sw::composite_over_background(b, {0, 0, 0});
      const std::string stem = s.dump_dir + "/" + name + "_view" + std::to_string(v);
      sw::write_image(a, stem + "_reference.png");
      sw::write_image(b, stem + "_serial.png");
      if (!serial_slices[v].rgba.empty()) {
        sw::Image c = serial_slices[v];
        sw::composite_over_background(c, {0, 0, 0});
        sw::write_image(c, stem + "_slice_samples.png");
      }
      if (!serial_post[v].rgba.empty()) {
        sw::Image c = serial_post[v];
        sw::composite_over_background(c, {0, 0, 0});
        sw::write_image(c, stem + "_post.png");
      }
    }
  }
  std::vector<ConfigResult> results;
  for (SerialConfig& sc : serial) {
    print_row(sc.result);
    if (s.error_classes) {
      double se = 0, n = 0;
      for (int k = 0; k < 4; ++k) se += sc.class_se[k], n += sc.class_n[k];
      std::printf("    squared error by pixel class (share of the pooled SE, pixels, RMSE within):");
      for (int k = 0; k < 4; ++k)
        std::printf(" %s %.1f%% %.1f%% %.2f;", kErrorClassNames[k], 100 * sc.class_se[k] / se, 100 * sc.class_n[k] / n,
                    sc.class_n[k] > 0 ? std::sqrt(sc.class_se[k] / (3 * sc.class_n[k])) : 0.0);
      std::printf("\n");
    }
    results.push_back(std::move(sc.result));
  }

  // The ray caster itself at coarser steps, on one thread like the serial renderer: another
  // method on the trade-off (one render per view: it is slow enough not to need a median).
  for (double step : s.rows.empty() ? std::vector<double>{1.0, 0.5} : std::vector<double>{}) {
    ConfigResult c;
    char label[96];
    std::snprintf(label, sizeof label, "raycast step=%g (1 thread)", step);
    c.name = label;
    c.family = "raycast";
    c.params = {{"step", step}, {"threads", 1}};
    sw::ReferenceOptions o = ro;
    o.step = step;
    o.threads = 1;
    for (size_t v = 0; v < kViews.size(); ++v) {
      sw::ReferenceStats st;
      sw::Image img = rc.render(make_view(kViews[v], s.size), o, &st);
      c.ms.push_back(st.ms);
      c.voxels += double(st.samples);
      ErrorSum e;
      e.add(img, refs[v]);
      c.rmse_view.push_back(e.rmse());
      c.error.add(img, refs[v]);
    }
    print_row(c);
    results.push_back(std::move(c));
  }

  // The parallel engine on loopback ranks.
  if (s.engine && s.rows.empty()) {
    struct EngineConfig {
      std::string method, compositing;
      std::vector<int> grid;  // [Pv, Ph]; empty = the paper's choice
      int slice_samples = 1;  // quality.slice_samples
    };
    // column_warp_over only differs from the exact order where a grid column has more than one
    // slab (Pv > 1), so it also runs on a forced 2 x Ph grid.
    const int ph = s.ranks / 2;
    std::vector<EngineConfig> configs = {{"1d", "automatic", {}},    {"2d", "automatic", {}},
                                         {"slice", "automatic", {}}, {"volume", "automatic", {}},
                                         {"2d", "column_warp_over", {}}};
    const int samples = sw::effective_slice_samples(vol->spacing, kSliceSamples);
    if (samples > 1) configs.push_back({"2d", "automatic", {}, samples});
    if (s.ranks >= 4 && s.ranks % 2 == 0) {
      configs.push_back({"2d", "automatic", {2, ph}});
      configs.push_back({"2d", "column_warp_over", {2, ph}});
    }
    std::vector<ConfigResult> eng(configs.size());
    sw::run_loopback(s.ranks, [&](sw::Communicator& comm) {
      sw::EngineSettings es;
      es.catalog.dirs = {s.data_dir};
      sw::Engine engine(comm, es);
      for (size_t k = 0; k < configs.size(); ++k) {
        ConfigResult& c = eng[k];  // written by rank 0 only
        if (comm.rank() == 0) {
          const EngineConfig& ec = configs[k];
          c.name = "engine P=" + std::to_string(s.ranks) + " " + ec.method +
                   (ec.grid.empty() ? "" : " " + std::to_string(ec.grid[0]) + "x" + std::to_string(ec.grid[1])) +
                   (ec.compositing == "automatic" ? "" : " " + ec.compositing) +
                   (ec.slice_samples > 1 ? " slice_samples=" + std::to_string(ec.slice_samples) : "");
          c.family = "engine";
          c.params = {{"ranks", s.ranks}, {"method", ec.method}, {"compositing", ec.compositing},
                      {"slice_samples", ec.slice_samples},
                      {"grid", ec.grid.empty() ? json(nullptr) : json(ec.grid)}};
          c.vs_serial_max = 0;
        }
        for (size_t v = 0; v < kViews.size(); ++v) {
          json req = {{"v", 1},
                      {"type", "render"},
                      {"id", int(k * 100 + v)},
                      {"dataset", name},
                      {"view", {{"azimuth", kViews[v].azimuth}, {"elevation", kViews[v].elevation}}},
                      {"width", s.size},
                      {"height", s.size},
                      {"transfer_function", preset_name},
                      {"method", configs[k].method},
                      {"compositing", configs[k].compositing},
                      {"quality", {{"slice_samples", configs[k].slice_samples}}},
                      {"format", "float"}};
          if (!configs[k].grid.empty()) req["grid"] = configs[k].grid;
          sw::Request r = sw::parse_request(req, comm.size());  // every rank: the same request
          std::vector<double> t;
          sw::Reply last;
          for (int q = 0; q <= s.engine_repeats; ++q) {  // q = 0: warm-up (repartition, encodings)
            sw::Reply rep = engine.handle(r);
            if (comm.rank() != 0) continue;
            if (!rep.header.value("ok", false)) {
              c.skipped = true;
              c.skip_reason = rep.header.contains("error") ? rep.header["error"].value("message", "error") : "error";
              continue;
            }
            if (q > 0) t.push_back(rep.header["timings_ms"]["total"].get<double>());
            if (q == 1) c.voxels += rep.header["voxels_composited"].get<double>();
            last = std::move(rep);
          }
          if (comm.rank() != 0 || c.skipped) continue;
          sw::Image img = from_float_payload(last.payload, s.size, s.size);
          if (v == 0) c.params["partition_first_view"] = last.header["partition"];
          c.ms.push_back(median(t));
          if (s.verbose) std::printf("    %s view %zu: %.1f ms\n", c.name.c_str(), v, c.ms.back());
          ErrorSum e;
          e.add(img, refs[v]);
          c.rmse_view.push_back(e.rmse());
          c.error.add(img, refs[v]);
          const sw::Image& same_setting = configs[k].slice_samples > 1 ? serial_slices[v] : serial_exact[v];
          c.vs_serial_max = std::max(c.vs_serial_max, max_abs_diff_255(img, same_setting));
        }
      }
    });
    for (ConfigResult& c : eng) {
      print_row(c);
      results.push_back(std::move(c));
    }
  }

  json out = {{"name", name},
              {"preset", preset_name},
              {"dims", vol->dims},
              {"spacing", {vol->spacing.x, vol->spacing.y, vol->spacing.z}},
              {"reference",
               {{"step", s.step},
                {"ms_median", median(ref_ms)},
                {"ms_per_view", ref_ms},
                {"threads", s.threads},
                {"samples_per_view", double(ref_samples) / kViews.size()},
                {"half_step_rmse", ref_self.rmse()},
                {"half_step_max_abs", ref_self.max_abs}}}};
  out["configs"] = json::array();
  for (const ConfigResult& c : results) out["configs"].push_back(c.to_json());
  return out;
}


// `v` with interpolated slices along any axis (render/interpolated_slices.h), `factor` per voxel slice.
std::shared_ptr<sw::Volume> resample_axis(const sw::Volume& v, int axis, int factor) {
  return std::make_shared<sw::Volume>(
      sw::interpolate_slices(v, 0, axis, factor, 0, sw::interpolated_dims(v.dims, axis, factor)[2]));
}

// The transfer function with its opacity per `ratio` times the reference length (a resampled
// volume's smallest spacing is shorter: the same physical opacity), densely resampled so the
// piecewise-linear function stays close to the original between its points.
sw::TransferFunction rescale_opacity(const sw::TransferFunction& tf, double ratio) {
  if (ratio == 1 || tf.opacity.empty()) return tf;
  sw::TransferFunction out = tf;
  const double lo = tf.opacity.front().value, hi = tf.opacity.back().value;
  out.opacity.clear();
  for (int n = 0; n <= 1024; ++n) {
    const double x = lo + (hi - lo) * n / 1024;
    out.opacity.push_back({x, sw::corrected_alpha(std::clamp(tf.opacity_at(x), 0.0, 1.0), ratio)});
  }
  return out;
}

// Catmull-Rom (cubic, a = -0.5) warp of an intermediate image: the bilinear warp's sharper sibling.
sw::Image warp_cubic(const sw::IntermediateImage& in, const sw::ViewFactorization& f, int w, int h) {
  sw::Image out(w, h);
  const sw::Affine2 inv = f.image_from_intermediate.inverse();
  auto kern = [](double t) {
    t = std::fabs(t);
    if (t < 1) return 1.5 * t * t * t - 2.5 * t * t + 1;
    if (t < 2) return -0.5 * t * t * t + 2.5 * t * t - 4 * t + 2;
    return 0.0;
  };
  for (int r = 0; r < h; ++r)
    for (int c = 0; c < w; ++c) {
      double u, v;
      inv.apply(c + 0.5, r + 0.5, &u, &v);
      u -= in.u0;
      v -= in.v0;
      const int u0 = int(std::floor(u)), v0 = int(std::floor(v));
      double acc[4] = {0, 0, 0, 0};
      for (int dv = -1; dv <= 2; ++dv)
        for (int du = -1; du <= 2; ++du) {
          const int x = u0 + du, y = v0 + dv;
          if (x < 0 || y < 0 || x >= in.width || y >= in.height) continue;
          const double wt = kern(u - x) * kern(v - y);
          const float* p = in.row(y) + size_t(x) * in.channels;
          for (int ch = 0; ch < 4; ++ch) acc[ch] += wt * p[in.channels == 2 ? (ch == 3 ? 1 : 0) : ch];
        }
      float* o = out.pixel(c, r);
      for (int ch = 0; ch < 4; ++ch) o[ch] = float(std::clamp(acc[ch], 0.0, 1.0));
    }
  return out;
}

// The serial pipeline by hand, so the diagnosis can swap its warp.
// With `normals_in`, those normal codes instead of the central differences of `vol`.
sw::IntermediateImage shear_warp_intermediate(const sw::Volume& vol, const sw::TransferFunction& tf,
                                              const sw::View& view, sw::ViewFactorization* f_out,
                                              const std::vector<uint16_t>* normals_in = nullptr, float ert = 1.0f) {
  const sw::ClassQuantizer q = sw::make_quantizer(vol, tf, 0);
  const std::vector<uint16_t> classes = sw::quantize_volume(vol, q),
                              normals = normals_in ? *normals_in : sw::compute_normals(vol);
  const sw::ClassificationTable table = sw::build_classification_table(tf, vol, q, tf.shading.enabled);
  const sw::ViewFactorization f = sw::factorize(sw::image_from_voxel(view, vol.dims, vol.spacing), vol.dims,
                                                vol.spacing);
  sw::EncodeInput in;
  in.classes = classes.data();
  in.normals = normals.data();
  in.dims = vol.dims;
  in.alpha = &table.alpha;
  in.axis_k = f.axis_k;
  sw::FrameTables frame;
  sw::build_frame_tables(table, f.sample_length, view.world_from_volume_rotation(), &frame);
  sw::IntermediateImage inter;
  inter.reset(0, 0, f.inter_width, f.inter_height, 4);
  if (table.shaded) sw::composite_slices(sw::encode_rle<sw::VoxelShaded>(in), f, frame, ert, 0, f.nk, inter, nullptr);
  else sw::composite_slices(sw::encode_rle<sw::VoxelUnshaded>(in), f, frame, ert, 0, f.nk, inter, nullptr);
  *f_out = f;
  return inter;
}

// The reference's rays taken at the intermediate pixels of `geom`'s factorization (bilinearly from a
// 4x reference image), the floor of any shear-warp whose intermediate image has geom's voxel pitch.
sw::IntermediateImage reference_at_intermediate(sw::ReferenceRaycaster& rc, const sw::ReferenceOptions& ro,
                                                const sw::Volume& geom, const sw::View& view, sw::ViewFactorization* f_out) {
  sw::View fine4 = view;
  fine4.width *= 4;
  fine4.height *= 4;
  const sw::Image r4 = rc.render(fine4, ro);
  const sw::ViewFactorization f =
      sw::factorize(sw::image_from_voxel(view, geom.dims, geom.spacing), geom.dims, geom.spacing);
  sw::IntermediateImage inter;
  inter.reset(0, 0, f.inter_width, f.inter_height, 4);
  for (int vv = 0; vv < f.inter_height; ++vv)
    for (int u = 0; u < f.inter_width; ++u) {
      double x, y;
      f.image_from_intermediate.apply(u, vv, &x, &y);
      const double px = 4 * x - 0.5, py = 4 * y - 0.5;
      const int x0 = int(std::floor(px)), y0 = int(std::floor(py));
      const double fx = px - x0, fy = py - y0;
      float* o = inter.row(vv) + size_t(u) * 4;
      for (int dy = 0; dy < 2; ++dy)
        for (int dx = 0; dx < 2; ++dx) {
          const int cx = x0 + dx, cy = y0 + dy;
          if (cx < 0 || cy < 0 || cx >= r4.width || cy >= r4.height) continue;
          const double w = (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy);
          for (int ch = 0; ch < 4; ++ch) o[ch] += float(w * r4.pixel(cx, cy)[ch]);
        }
    }
  *f_out = f;
  return inter;
}

// One diagnosis line: renders the views with `render`, compares each with refs[v] and prints the
// pooled and per-view RMSE (and `ms` when > 0); with a dump folder, writes each image (over black)
// as <name>_v<view>_<label>.png.
void report_line(const Settings& s, const std::string& name, const std::string& label,
                 const std::function<sw::Image(size_t)>& render, const std::vector<sw::Image>& refs, double ms = 0) {
  ErrorSum all;
  std::string per;
  for (size_t v = 0; v < kViews.size(); ++v) {
    ErrorSum e;
    const sw::Image img = render(v);
    if (!s.dump_dir.empty()) {
      fs::create_directories(s.dump_dir);
      std::string stem = label;
      for (char& ch : stem)
        if (!std::isalnum(static_cast<unsigned char>(ch))) ch = '_';
      sw::Image over = img;
      sw::composite_over_background(over, {0, 0, 0});
      sw::write_image(over, s.dump_dir + "/" + name + "_v" + std::to_string(v) + "_" + stem + ".png");
    }
    e.add(img, refs[v]);
    all.add(img, refs[v]);
    char b[32];
    std::snprintf(b, sizeof b, " %5.2f", e.rmse());
    per += b;
  }
  std::printf("  %-58s RMSE %6.3f bias %+5.2f | per view%s", label.c_str(), all.rmse(), all.bias(), per.c_str());
  if (ms > 0) std::printf(" | %.2f ms", ms);  // rough: 3 renders, not interleaved
  std::printf("\n");
}

// What every diagnosis starts from: the data set, its TF (--tf, or the data set's preset) and the
// reference's options (--step, --threads).
struct DiagnosisInputs {
  std::shared_ptr<sw::Volume> vol;
  sw::TransferFunction tf;
  sw::ReferenceOptions ro;
};

DiagnosisInputs diagnosis_inputs(const Settings& s, const std::string& name) {
  DiagnosisInputs in;
  in.vol = std::make_shared<sw::Volume>(sw::load_volume((fs::path(s.data_dir) / (name + ".json")).string()));
  in.tf = sw::load_transfer_function(s.tf.empty() ? preset_for(name) : s.tf);
  in.ro.step = s.step;
  in.ro.threads = s.threads;
  return in;
}

// --diagnose: where a data set's error comes from. Each line renders the 6 views one way and
// compares with a reference (the standard one unless said), printing pooled and per-view RMSE.
int diagnose(const Settings& s, const std::string& name) {
  const DiagnosisInputs in = diagnosis_inputs(s, name);
  const std::shared_ptr<sw::Volume>& vol = in.vol;
  const sw::TransferFunction& tf = in.tf;
  sw::ReferenceRaycaster rc(vol, tf);
  sw::ReferenceOptions ro = in.ro;
  sw::ReferenceOptions ro_flat = ro;
  ro_flat.shading = false;
  std::vector<sw::Image> ref, ref_flat;
  for (const ViewSpec& vs : kViews) {
    ref.push_back(rc.render(make_view(vs, s.size), ro));
    ref_flat.push_back(rc.render(make_view(vs, s.size), ro_flat));
  }
  if (!s.dump_dir.empty())
    for (size_t v = 0; v < kViews.size(); ++v) {
      fs::create_directories(s.dump_dir);
      sw::Image over = ref[v];
      sw::composite_over_background(over, {0, 0, 0});
      sw::write_image(over, s.dump_dir + "/" + name + "_v" + std::to_string(v) + "_reference.png");
    }
  auto report = [&](const std::string& label, const std::function<sw::Image(size_t)>& render, bool flat,
                    double ms = 0) { report_line(s, name, label, render, flat ? ref_flat : ref, ms); };
  auto shear_warp = [&](std::shared_ptr<const sw::Volume> volume, std::optional<bool> shading, double* ms_out) {
    auto r = std::make_shared<sw::Renderer>(volume);
    auto min_spacing = [](const sw::Volume& w) { return std::min({w.spacing.x, w.spacing.y, w.spacing.z}); };
    r->set_transfer_function(rescale_opacity(tf, min_spacing(*volume) / min_spacing(*vol)));
    auto times = std::make_shared<std::vector<double>>();
    return std::function<sw::Image(size_t)>([=](size_t v) {
      sw::RenderOptions o;
      o.shading = shading;
      const sw::View view = make_view(kViews[v], s.size);
      r->render(view, o);
      std::vector<double> t;
      sw::Image img;
      for (int q = 0; q < 3; ++q) {
        sw::RenderStats st;
        img = r->render(view, o, &st);
        t.push_back(st.composite_ms + st.warp_ms);
      }
      times->push_back(median(t));
      if (v + 1 == kViews.size() && ms_out) *ms_out = median(*times);
      return img;
    });
  };
  std::printf("\n== diagnose %s (%s), views:", name.c_str(), preset_for(name).c_str());
  for (const ViewSpec& vs : kViews) {
    const sw::View view = make_view(vs, s.size);
    const sw::ViewFactorization f = sw::factorize(sw::image_from_voxel(view, vol->dims, vol->spacing), vol->dims,
                                                  vol->spacing);
    std::printf(" (%g,%g) k=%c", vs.azimuth, vs.elevation, "xyz"[f.axis_k]);
  }
  std::printf("\n");
  double ms = 0;
  report("shear-warp as is", shear_warp(vol, std::nullopt, &ms), false);
  std::printf("    (%.2f ms)\n", ms);
  report("shear-warp unshaded vs reference unshaded", shear_warp(vol, false, &ms), true);
  for (double step : {0.5, 1.0, 2.0})
    report("reference at step " + std::to_string(step).substr(0, 3) + " (post-classified)", [&](size_t v) {
      sw::ReferenceOptions o = ro;
      o.step = step;
      return rc.render(make_view(kViews[v], s.size), o);
    }, false);
  // The coarsest axis resampled (intermediate slices along it, and finer in-slice sampling where
  // it lies in the slices), then every axis: how much is sample density of the pre-classified field.
  int coarse = 0;
  for (int a = 1; a < 3; ++a)
    if (vol->spacing[a] > vol->spacing[coarse]) coarse = a;
  for (int factor : {2, 4}) {
    auto rv = resample_axis(*vol, coarse, factor);
    report("shear-warp, axis " + std::string(1, "xyz"[coarse]) + " resampled x" + std::to_string(factor),
           shear_warp(rv, std::nullopt, &ms), false);
    std::printf("    (%.2f ms)\n", ms);
    report("  same, unshaded", shear_warp(rv, false, &ms), true);
  }
  // The reference's rays at the intermediate image's pixels, then the shear-warp's 2D warp:
  // how much of the error is the warp's bilinear reconstruction alone (4x reference, bilinear).
  // Intermediate slices along each view's principal axis instead (the volume resampled along it;
  // opacity rescaled where that axis becomes the finest).
  std::vector<std::function<sw::Image(size_t)>> by_axis(3);
  report("shear-warp, each view's principal axis resampled x2", [&](size_t v) {
    const sw::View view = make_view(kViews[v], s.size);
    const int k = sw::factorize(sw::image_from_voxel(view, vol->dims, vol->spacing), vol->dims, vol->spacing).axis_k;
    if (!by_axis[k]) by_axis[k] = shear_warp(resample_axis(*vol, k, 2), std::nullopt, nullptr);
    return by_axis[k](v);
  }, false);
  std::vector<sw::IntermediateImage> ref_inter;
  report("reference at the intermediate pixels, warped", [&](size_t v) {
    const sw::View view = make_view(kViews[v], s.size);
    sw::ViewFactorization f;
    sw::IntermediateImage inter = reference_at_intermediate(rc, ro, *vol, view, &f);
    sw::Image out(view.width, view.height);
    sw::warp_intermediate(inter, f, sw::WarpOwnership{}, out);
    ref_inter.push_back(std::move(inter));
    return out;
  }, false);
  report("  same, Catmull-Rom warp", [&](size_t v) {
    const sw::View view = make_view(kViews[v], s.size);
    const sw::ViewFactorization f = sw::factorize(sw::image_from_voxel(view, vol->dims, vol->spacing), vol->dims,
                                                  vol->spacing);
    return warp_cubic(ref_inter[v], f, s.size, s.size);
  }, false);
  report("shear-warp, Catmull-Rom warp", [&](size_t v) {
    sw::ViewFactorization f;
    const sw::IntermediateImage inter = shear_warp_intermediate(*vol, tf, make_view(kViews[v], s.size), &f);
    return warp_cubic(inter, f, s.size, s.size);
  }, false);
  auto iso2 = resample_axis(*resample_axis(*resample_axis(*vol, 0, 2), 1, 2), 2, 2);
  report("shear-warp, every axis resampled x2", shear_warp(iso2, std::nullopt, &ms), false);
  std::printf("    (%.2f ms)\n", ms);
  report("  same, unshaded", shear_warp(iso2, false, &ms), true);
  return 0;
}

// Normal codes for `g`, which interpolates `from` `factor` x along z: the original's central-difference
// gradients interpolated linearly to g's slices (the reference's gradient field), not g's own differences.
std::vector<uint16_t> interpolated_gradient_normals(const sw::Volume& from, const sw::Volume& g, int factor) {
  return sw::interpolated_normals(from, 0, from.dims[2], 2, factor, 0, g.dims[2]);  // uncapped: x4 too
}

// Shear-warp with classification after interpolation: slice by slice, each intermediate pixel
// interpolates the scalar value (and the central-difference gradient) bilinearly inside the
// slice, then classifies, shades with the exact normal and opacity-corrects it, as the reference
// does at its samples. Unoptimised (no run-length skipping): what a post-classified compositing
// loop would reach, on the same slices, intermediate image and warp as shear-warp.
// With `from` (the volume g interpolates `factor` x along z), the normals are the original volume's
// central-difference gradients interpolated linearly (the reference's gradient field), instead of
// central differences of the interpolated volume.
//
// PostEmulation::preintegrate = n: each sample integrates the ray's segment from the previous slice's
// sample at the same intermediate pixel (the front) to itself, the value linear along it, by n
// sub-samples (pre-integration), shaded with the gradient interpolated between the front's and its own at
// the segment's opacity-weighted position. fronts_at_edge: a front below the transfer function's
// transparent edge (the last zero-opacity point before the first visible one) takes the edge's value,
// as a loop that skips transparent runs would have to (it does not store those voxels).
// unit_gradients: each voxel's gradient (of g, after the interpolation along z) normalised before the
// in-slice interpolation, as the renderer's normal codes hold directions only, no magnitudes (unquantised).
struct PostEmulation {
  int preintegrate = 0;         // sub-samples per segment; 0: each sample classified alone
  bool fronts_at_edge = false;  // fronts below the transparent edge at the edge
  bool unit_gradients = false;  // gradients without their magnitudes
  // hybrid (opacity post-classified, colour pre-classified): each tap is classified and shaded alone (its
  // own gradient), c_t = a_t (rgb_t d_t + s_t), and the sample's opacity is the post-classified a(x).
  // 1: colour a(x) sum w c_t / sum w a_t (opacity-weighted); 2: colour sum w c_t unscaled;
  // 3: colour rgb(x) post, shading terms opacity-weighted from the taps, sum w a_t d_t / sum w a_t.
  int hybrid = 0;
};

sw::IntermediateImage post_classified_intermediate(const sw::Volume& g, const sw::TransferFunction& tf,
                                                   const sw::View& view, sw::ViewFactorization* f_out,
                                                   const sw::Volume* from = nullptr, int factor = 1,
                                                   PostEmulation emu = {}) {
  const sw::ViewFactorization f = sw::factorize(sw::image_from_voxel(view, g.dims, g.spacing), g.dims, g.spacing);
  const int nx = g.dims[0], ny = g.dims[1], nz = g.dims[2];
  const size_t stride[3] = {1, size_t(nx), size_t(nx) * ny};
  const double sp[3] = {g.spacing.x, g.spacing.y, g.spacing.z};
  const bool shaded = tf.shading.enabled;
  std::vector<float> grad;
  if (shaded) {
    grad.resize(g.voxel_count() * 3);
    const int n[3] = {nx, ny, nz};
    for (int z = 0; z < nz; ++z)
      for (int y = 0; y < ny; ++y)
        for (int x = 0; x < nx; ++x) {
          const int p[3] = {x, y, z};
          const size_t o = size_t(z) * stride[2] + size_t(y) * stride[1] + x;
          for (int a = 0; a < 3; ++a) {
            const int lo = std::max(0, p[a] - 1), hi = std::min(n[a] - 1, p[a] + 1);
            grad[3 * o + a] = hi > lo ? float((g.data[o + (hi - p[a]) * stride[a]] - g.data[o - (p[a] - lo) * stride[a]]) /
                                              ((hi - lo) * sp[a]))
                                      : 0.0f;
          }
        }
    if (from) {  // the original's gradients, interpolated along z to g's slices
      const sw::Volume& o = *from;
      const size_t plane = size_t(nx) * ny;
      std::vector<float> og(o.voxel_count() * 3);
      const int n[3] = {o.dims[0], o.dims[1], o.dims[2]};
      const size_t ost[3] = {1, size_t(n[0]), plane};
      const double osp[3] = {o.spacing.x, o.spacing.y, o.spacing.z};
      for (int z = 0; z < n[2]; ++z)
        for (int y = 0; y < n[1]; ++y)
          for (int x = 0; x < n[0]; ++x) {
            const int p[3] = {x, y, z};
            const size_t q = size_t(z) * plane + size_t(y) * n[0] + x;
            for (int a = 0; a < 3; ++a) {
              const int lo = std::max(0, p[a] - 1), hi = std::min(n[a] - 1, p[a] + 1);
              og[3 * q + a] = hi > lo ? float((o.data[q + (hi - p[a]) * ost[a]] - o.data[q - (p[a] - lo) * ost[a]]) /
                                              ((hi - lo) * osp[a]))
                                      : 0.0f;
            }
          }
      for (int z = 0; z < nz; ++z) {
        const int za = z / factor, zb = std::min(za + 1, n[2] - 1);
        const float w = float(z % factor) / factor;
        for (size_t q = 0; q < plane; ++q)
          for (int a = 0; a < 3; ++a)
            grad[3 * (size_t(z) * plane + q) + a] =
                og[3 * (size_t(za) * plane + q) + a] * (1 - w) + og[3 * (size_t(zb) * plane + q) + a] * w;
      }
    }
    if (emu.unit_gradients)  // per voxel of g, as its normal code
      for (size_t q = 0; q < grad.size(); q += 3) {
        const double l = std::sqrt(double(grad[q]) * grad[q] + double(grad[q + 1]) * grad[q + 1] +
                                   double(grad[q + 2]) * grad[q + 2]);
        if (l > 0) grad[q] = float(grad[q] / l), grad[q + 1] = float(grad[q + 1] / l), grad[q + 2] = float(grad[q + 2] / l);
      }
  }
  const double lo_v = g.value_range[0], span = g.value_range[1] - g.value_range[0];
  const bool normalized = tf.domain == sw::TfDomain::normalized;
  const sw::Mat3 world_from_physical = view.world_from_volume_rotation();
  struct EyeLight {
    sw::Vec3 l, h;
    double intensity;
  };
  std::vector<EyeLight> lights;
  for (const sw::Light& li : tf.shading.lights) {
    const sw::Vec3 l = sw::normalize(li.direction);
    lights.push_back({l, sw::normalize(l + sw::Vec3{0, 0, 1}), li.intensity});
  }
  const sw::Shading& sh = tf.shading;
  const double d = f.sample_length;
  sw::IntermediateImage inter;
  inter.reset(0, 0, f.inter_width, f.inter_height, 4);
  // Pre-integration: per intermediate pixel, the front's value (NaN: none) and gradient.
  std::vector<double> front_value(size_t(f.inter_width) * f.inter_height, std::nan(""));
  std::vector<sw::Vec3> front_gradient(front_value.size(), sw::Vec3{0, 0, 0});
  double edge = tf.opacity.empty() ? 0.0 : tf.opacity.front().value;  // the transparent edge (fronts_at_edge)
  for (size_t p = 0; p < tf.opacity.size() && !(tf.opacity[p].alpha > 0); ++p) edge = tf.opacity[p].value;
  const size_t si = stride[f.axis_i], sj = stride[f.axis_j], sk = stride[f.axis_k];
  for (int m = 0; m < f.nk; ++m) {
    const int k = f.slice_at(m);
    const double ou = f.offset_u(k), ov = f.offset_v(k);
    for (int v = 0; v < f.inter_height; ++v) {
      const double j = v - ov;
      if (j < 0 || j > f.nj - 1) continue;
      const int j0 = std::min(int(j), std::max(0, f.nj - 2));
      const double fj = j - j0;
      const size_t dj = f.nj > 1 ? sj : 0;
      for (int u = 0; u < f.inter_width; ++u) {
        const double i = u - ou;
        if (i < 0 || i > f.ni - 1) continue;
        float* px = inter.row(v) + size_t(u) * 4;
        if (px[3] >= 1) continue;
        const int i0 = std::min(int(i), std::max(0, f.ni - 2));
        const double fi = i - i0;
        const size_t di = f.ni > 1 ? si : 0;
        const size_t o0 = size_t(k) * sk + size_t(j0) * sj + size_t(i0) * si;
        const size_t o[4] = {o0, o0 + di, o0 + dj, o0 + di + dj};
        const double w[4] = {(1 - fi) * (1 - fj), fi * (1 - fj), (1 - fi) * fj, fi * fj};
        double sv = 0;
        for (int q = 0; q < 4; ++q) sv += w[q] * g.data[o[q]];
        const double x = normalized ? (span > 0 ? (sv - lo_v) / span : 0.0) : sv;
        // The sample alone (a slab of length d), or the segment from the front (pre-integrated): its
        // premultiplied unlit colour, opacity, and opacity-weighted position (0 front .. 1 back).
        const size_t pix = size_t(v) * f.inter_width + u;
        double x_front = front_value[pix];
        front_value[pix] = x;
        if (emu.fronts_at_edge && x_front < edge) x_front = edge;
        double a_h = 0, seg[3] = {0, 0, 0}, t_mean = 1;
        auto add = [&](double xv, double length, double t) {  // a sub-sample behind what is in seg
          const double al = std::clamp(tf.opacity_at(xv), 0.0, 1.0);
          if (!(al > 0)) return;
          const double ah = (al >= 1 ? 1.0 : -std::expm1(length * std::log1p(-al))) * (1 - a_h);
          const sw::Vec3 cv = tf.color_at(xv);
          seg[0] += ah * std::clamp(cv.x, 0.0, 1.0);
          seg[1] += ah * std::clamp(cv.y, 0.0, 1.0);
          seg[2] += ah * std::clamp(cv.z, 0.0, 1.0);
          t_mean = (t_mean * a_h + t * ah) / (a_h + ah);
          a_h += ah;
        };
        if (emu.preintegrate > 0 && !std::isnan(x_front)) {
          for (int q = 0; q < emu.preintegrate; ++q) {
            const double t = (q + 0.5) / emu.preintegrate;
            add(x_front + (x - x_front) * t, d / emu.preintegrate, t);
          }
        } else {
          add(x, d, 1);
        }
        sw::Vec3 gv{0, 0, 0};
        if (shaded) {
          for (int q = 0; q < 4; ++q) gv = gv + w[q] * sw::Vec3{grad[3 * o[q]], grad[3 * o[q] + 1], grad[3 * o[q] + 2]};
          const sw::Vec3 g_back = gv;
          if (t_mean < 1) gv = (1 - t_mean) * front_gradient[pix] + t_mean * gv;
          front_gradient[pix] = g_back;
        }
        if (!(a_h > 0)) continue;
        auto light = [&](const sw::Vec3& gvec, double* dif, double* spe) {
          *dif = 1, *spe = 0;
          if (!shaded) return;
          const double gl = sw::length(gvec);
          if (!(gl > 0)) return;
          const sw::Vec3 nrm = world_from_physical * ((-1.0 / gl) * gvec);
          *dif = sh.ambient;
          for (const EyeLight& el : lights) {
            *dif += sh.diffuse * el.intensity * std::fabs(sw::dot(nrm, el.l));
            *spe += sh.specular * el.intensity * std::pow(std::fabs(sw::dot(nrm, el.h)), sh.shininess);
          }
        };
        double diffuse = 1, specular = 0;
        light(gv, &diffuse, &specular);
        if (emu.hybrid > 0) {  // each tap classified and lit alone, as pre-classification does
          double c[3] = {0, 0, 0}, wa = 0, wd = 0, ws = 0;
          for (int q = 0; q < 4; ++q) {
            const double xt = normalized ? (span > 0 ? (g.data[o[q]] - lo_v) / span : 0.0) : g.data[o[q]];
            const double al = std::clamp(tf.opacity_at(xt), 0.0, 1.0);
            if (!(al > 0) || !(w[q] > 0)) continue;
            const double ah = al >= 1 ? 1.0 : -std::expm1(d * std::log1p(-al));
            const sw::Vec3 cv = tf.color_at(xt);
            double dt = 1, st = 0;
            if (shaded) light(sw::Vec3{grad[3 * o[q]], grad[3 * o[q] + 1], grad[3 * o[q] + 2]}, &dt, &st);
            c[0] += w[q] * ah * (std::clamp(cv.x, 0.0, 1.0) * dt + st);
            c[1] += w[q] * ah * (std::clamp(cv.y, 0.0, 1.0) * dt + st);
            c[2] += w[q] * ah * (std::clamp(cv.z, 0.0, 1.0) * dt + st);
            wa += w[q] * ah, wd += w[q] * ah * dt, ws += w[q] * ah * st;
          }
          const double T = 1 - px[3];
          for (int ch = 0; ch < 3; ++ch) {
            double col = seg[ch] * diffuse + a_h * specular;  // no tap visible: as post
            if (wa > 0) {
              if (emu.hybrid == 1) col = a_h * c[ch] / wa;
              else if (emu.hybrid == 2) col = c[ch];
              else col = seg[ch] * (wd / wa) + a_h * (ws / wa);
            }
            px[ch] += float(T * col);
          }
          px[3] += float(T * a_h);
          continue;
        }
        const double T = 1 - px[3];
        for (int ch = 0; ch < 3; ++ch) px[ch] += float(T * (seg[ch] * diffuse + a_h * specular));
        px[3] += float(T * a_h);
      }
    }
  }
  *f_out = f;
  return inter;
}

// --diagnose-floor: the intermediate-image floor and the warp filter, for the voxel slices and for
// slice_samples 2 (the coarsest axis resampled x2, whose intermediate image is finer in x and y views).
int diagnose_floor(const Settings& s, const std::string& name, bool floors) {
  const DiagnosisInputs in = diagnosis_inputs(s, name);
  const std::shared_ptr<sw::Volume>& vol = in.vol;
  const sw::TransferFunction& tf = in.tf;
  sw::ReferenceRaycaster rc(vol, tf);
  sw::ReferenceOptions ro = in.ro;
  std::vector<sw::Image> ref;
  for (const ViewSpec& vs : kViews) ref.push_back(rc.render(make_view(vs, s.size), ro));
  if (!s.dump_dir.empty())
    for (size_t v = 0; v < kViews.size(); ++v) {
      fs::create_directories(s.dump_dir);
      sw::Image r = ref[v];
      sw::composite_over_background(r, {0, 0, 0});
      sw::write_image(r, s.dump_dir + "/" + name + "_v" + std::to_string(v) + "_reference.png");
    }
  auto report = [&](const std::string& label, const std::function<sw::Image(size_t)>& render) {
    report_line(s, name, label, render, ref);
  };
  int coarse = 0;
  for (int a = 1; a < 3; ++a)
    if (vol->spacing[a] > vol->spacing[coarse]) coarse = a;
  std::printf("\n== %s %s (%s)\n", floors ? "diagnose-floor" : "diagnose-post", name.c_str(),
              s.tf.empty() ? preset_for(name).c_str() : s.tf.c_str());
  std::vector<std::pair<std::string, std::shared_ptr<const sw::Volume>>> geoms = {
      {"voxel slices", vol}, {"slice_samples 2", resample_axis(*vol, coarse, 2)}};
  if (s.hybrid_only) geoms.erase(geoms.begin());
  if (!floors && !s.hybrid_only) {
    geoms.push_back({"slice_samples 4", resample_axis(*vol, coarse, 4)});
    geoms.push_back({"every axis x2", resample_axis(*resample_axis(*resample_axis(*vol, 0, 2), 1, 2), 2, 2)});
    for (double step : {1.0, 1.25, 1.5})
      report("reference at step " + std::to_string(step).substr(0, 4), [&](size_t v) {
        sw::ReferenceOptions o = ro;
        o.step = step;
        return rc.render(make_view(kViews[v], s.size), o);
      });
  }
  for (const auto& [label, geom] : geoms) {
    const double ratio = std::min({geom->spacing.x, geom->spacing.y, geom->spacing.z}) /
                         std::min({vol->spacing.x, vol->spacing.y, vol->spacing.z});
    const sw::TransferFunction gtf = rescale_opacity(tf, ratio);  // opacity per the geometry's smallest spacing
    if (!floors) {
      std::vector<sw::IntermediateImage> pi(kViews.size());
      std::vector<sw::ViewFactorization> pf(kViews.size());
      for (size_t v = 0; v < kViews.size(); ++v)
        pi[v] = post_classified_intermediate(*geom, gtf, make_view(kViews[v], s.size), &pf[v]);
      report(label + ": classified after interpolation, bilinear", [&](size_t v) {
        sw::Image out(s.size, s.size);
        sw::warp_intermediate(pi[v], pf[v], sw::WarpOwnership{}, out);
        return out;
      });
      if (coarse == 2 && geom != vol && label.rfind("slice_samples", 0) == 0) {
        const int factor = (geom->dims[2] - 1) / std::max(1, vol->dims[2] - 1);
        // The shear-warp itself (pre-classified), its interpolated slices shaded with the original's
        // gradients interpolated instead of their own central differences.
        const std::vector<uint16_t> nrm = interpolated_gradient_normals(*vol, *geom, factor);
        report(label + ": shear-warp, own central differences", [&](size_t v) {
          sw::ViewFactorization f;
          const sw::IntermediateImage in = shear_warp_intermediate(*geom, gtf, make_view(kViews[v], s.size), &f);
          sw::Image out(s.size, s.size);
          sw::warp_intermediate(in, f, sw::WarpOwnership{}, out);
          return out;
        });
        for (float ert : {1.0f, 0.95f}) {
          const std::string at = ert < 1 ? ", ERT 0.95" : "";
          report(label + ": shear-warp, the original's gradients interpolated" + at, [&](size_t v) {
            sw::ViewFactorization f;
            const sw::IntermediateImage in =
                shear_warp_intermediate(*geom, gtf, make_view(kViews[v], s.size), &f, &nrm, ert);
            sw::Image out(s.size, s.size);
            sw::warp_intermediate(in, f, sw::WarpOwnership{}, out);
            return out;
          });
        }
        for (size_t v = 0; v < kViews.size(); ++v)
          pi[v] = post_classified_intermediate(*geom, gtf, make_view(kViews[v], s.size), &pf[v], vol.get(), factor);
        report(label + ": same, the original's gradients interpolated", [&](size_t v) {
          sw::Image out(s.size, s.size);
          sw::warp_intermediate(pi[v], pf[v], sw::WarpOwnership{}, out);
          return out;
        });
        // Pre-integration along the ray, and what the gradients' magnitudes do (PostEmulation).
        std::vector<std::pair<std::string, PostEmulation>> emulations = {
            {"  + pre-integrated segments (2 sub-samples)", {2, false, false}},
            {"  + pre-integrated, fronts below the edge at the edge", {2, true, false}},
            {"  + pre-integrated, 16 sub-samples, fronts at the edge", {16, true, false}},
            {"  same as 'the original's gradients', unit gradients", {0, false, true}},
            {"  + pre-integrated, fronts at the edge, unit gradients", {2, true, true}}};
        if (s.hybrid_only) emulations.clear();
        for (int h = 1; h <= 3; ++h) {
          PostEmulation e;
          e.hybrid = h;
          emulations.push_back({std::string("  hybrid ") + std::to_string(h) +
                                    (h == 1   ? ": opacity post, colour pre opacity-weighted"
                                     : h == 2 ? ": opacity post, colour pre unscaled"
                                              : ": opacity and colour post, shading pre opacity-weighted"),
                                e});
        }
        for (const auto& [what, emu] : emulations) {
          for (size_t v = 0; v < kViews.size(); ++v)
            pi[v] = post_classified_intermediate(*geom, gtf, make_view(kViews[v], s.size), &pf[v], vol.get(), factor,
                                                 emu);
          report(label + ":" + what, [&](size_t v) {
            sw::Image out(s.size, s.size);
            sw::warp_intermediate(pi[v], pf[v], sw::WarpOwnership{}, out);
            return out;
          });
        }
      }
      continue;
    }
    std::vector<sw::IntermediateImage> ri(kViews.size()), si(kViews.size());
    std::vector<sw::ViewFactorization> rf(kViews.size()), sf(kViews.size());
    for (size_t v = 0; v < kViews.size(); ++v) {
      ri[v] = reference_at_intermediate(rc, ro, *geom, make_view(kViews[v], s.size), &rf[v]);
      si[v] = shear_warp_intermediate(*geom, tf, make_view(kViews[v], s.size), &sf[v]);
    }
    auto bilinear = [&](const sw::IntermediateImage& in, const sw::ViewFactorization& f) {
      sw::Image out(s.size, s.size);
      sw::warp_intermediate(in, f, sw::WarpOwnership{}, out);
      return out;
    };
    report(label + ": bilinear warp", [&](size_t v) { return bilinear(si[v], sf[v]); });
    report(label + ": Catmull-Rom warp", [&](size_t v) { return warp_cubic(si[v], sf[v], s.size, s.size); });
    report(label + ": reference rays at its intermediate pixels, bilinear", [&](size_t v) { return bilinear(ri[v], rf[v]); });
    report(label + ": same rays, Catmull-Rom", [&](size_t v) { return warp_cubic(ri[v], rf[v], s.size, s.size); });
    std::vector<sw::IntermediateImage> pi(kViews.size());
    std::vector<sw::ViewFactorization> pf(kViews.size());
    for (size_t v = 0; v < kViews.size(); ++v)
      pi[v] = post_classified_intermediate(*geom, tf, make_view(kViews[v], s.size), &pf[v]);
    report(label + ": classified after interpolation, bilinear", [&](size_t v) { return bilinear(pi[v], pf[v]); });
    report(label + ": same, Catmull-Rom", [&](size_t v) { return warp_cubic(pi[v], pf[v], s.size, s.size); });
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Settings s;
  const fs::path root = repo_root();
  s.data_dir = (root / ".." / "shared" / "data").lexically_normal().string();
  s.json_path = (root / "results" / "error_vs_time.json").string();
  std::string datasets = "mrbrain,engine,cthead";
  CLI::App app{"bench_error_vs_time: image error against a reference ray caster versus frame time, per method and "
               "quality setting"};
  app.add_option("--data", s.data_dir, "directory with the volume JSON sidecars")->capture_default_str();
  app.add_option("--datasets", datasets, "comma-separated data set names (<data>/<name>.json)")->capture_default_str();
  app.add_option("--size", s.size, "square image size")->capture_default_str()->check(CLI::Range(8, 4096));
  app.add_option("--repeats", s.repeats, "serial renders per view and config (median)")
      ->capture_default_str()
      ->check(CLI::Range(1, 100));
  app.add_option("--engine-repeats", s.engine_repeats, "engine renders per view and config (median)")
      ->capture_default_str()
      ->check(CLI::Range(1, 100));
  app.add_option("--ranks", s.ranks, "loopback ranks of the engine")->capture_default_str()->check(CLI::Range(1, 64));
  app.add_option("--step", s.step, "reference sample step in smallest spacings")
      ->capture_default_str()
      ->check(CLI::Range(1e-3, 4.0));
  app.add_option("--threads", s.threads, "reference threads (0 = hardware concurrency)")->capture_default_str();
  app.add_flag("--no-engine", [&s](int64_t) { s.engine = false; }, "skip the parallel engine configurations");
  app.add_flag("--verbose", s.verbose, "print every engine frame's time");
  app.add_option("--dump-dir", s.dump_dir, "write reference and exact serial PNGs per view here (for inspection)");
  bool diag = false, diag_floor = false, diag_post = false;
  app.add_flag("--diagnose-post", diag_post, "print post-classified shear-warp (unoptimised) at several slice densities (no JSON)");
  app.add_flag("--diagnose-hybrid", s.hybrid_only,
               "with --diagnose-post: only slice_samples 2 and the hybrid emulations (opacity post, colour pre)");
  app.add_flag("--diagnose-floor", diag_floor, "print the intermediate-image floor and the warp filter's share (no JSON)");
  app.add_option("--tf", s.tf, "with --diagnose*: transfer function (preset or JSON file) instead of the data set's");
  app.add_flag("--diagnose", diag, "print where each data set's error comes from (no timing table, no JSON)");
  auto* json_opt = app.add_option("--json", s.json_path, "results file")->capture_default_str();
  app.add_option("--rows", s.rows,
                 "A/B: only the serial rows with these labels (as printed; repeat the option per row), no ray caster "
                 "or engine rows, no JSON unless --json is given");
  app.add_flag("--error-classes", s.error_classes,
               "print each serial row's squared error split by pixel class (opaque surface, coverage, background)");
  app.add_flag("--min-time", s.min_time,
               "a view's time is its fastest repeat instead of the median (A/B of a code change on a busy host: other "
               "processes only ever add time)");
  CLI11_PARSE(app, argc, argv);
  const bool write_json = s.rows.empty() || json_opt->count() > 0;
  std::setvbuf(stdout, nullptr, _IOLBF, 0);  // progress lines as they come, also into a file
  s.datasets = split_list(datasets);
  if (s.threads <= 0) s.threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));

  if (diag_floor) {
    for (const std::string& name : s.datasets) diagnose_floor(s, name, true);
    return 0;
  }
  if (diag_post) {
    for (const std::string& name : s.datasets) diagnose_floor(s, name, false);
    return 0;
  }
  if (diag) {
    for (const std::string& name : s.datasets) diagnose(s, name);
    return 0;
  }
  auto t0 = Clock::now();
  json doc = {{"tool", "bench_error_vs_time"},
              {"size", s.size},
              {"views", json::array()},
              {"repeats", s.repeats},
              {"engine_repeats", s.engine_repeats},
              {"ranks", s.ranks},
              {"metric",
               "RMSE and max abs difference of premultiplied RGB (image over black), 0..255 scale, unrounded, pooled "
               "over all pixels of all views, against the reference ray caster"},
              {"time",
               "serial: median composite+warp ms per frame; interactive: half-size composite+warp+upsample; engine: "
               "median reply timings_ms.total (loopback ranks as threads)"},
              {"hardware_threads", std::thread::hardware_concurrency()}};
  for (const ViewSpec& v : kViews) doc["views"].push_back({{"azimuth", v.azimuth}, {"elevation", v.elevation}});
  doc["datasets"] = json::array();
  try {
    for (const std::string& name : s.datasets) doc["datasets"].push_back(run_dataset(s, name));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_error_vs_time: %s\n", e.what());
    return 1;
  }
  doc["total_s"] = ms_since(t0) / 1000;
  if (!write_json) return 0;
  fs::create_directories(fs::path(s.json_path).parent_path());
  std::ofstream(s.json_path) << doc.dump(1) << "\n";
  std::printf("\nwrote %s (%.0f s)\n", s.json_path.c_str(), ms_since(t0) / 1000);
  return 0;
}
