// bench_encode.cpp: frame encoders side by side on rendered frames, one core: the previous encoders
// (OpenImageIO: libpng at zlib level 2, libjpeg), our PNG writer (libdeflate at several levels, and
// deflate_runs: Huffman-coded literals and zero runs) with several row filters, libspng, TurboJPEG, WebP
// lossy and lossless.
//
// Frames: sw::Renderer views of CThead (data/cthead.json, ct-bone) and the MR brain
// (../shared/data/mrbrain.json, mr-brain), transparent background, at 256x256 and 512x512.
// Time: what rank 0 pays per frame, from the float image to the encoded bytes (the 8-bit conversion
// included, as encode_image does it); every variant encodes every frame --repeats times, interleaved
// (repeat, frame, variant) so that a noisy neighbour hits all variants alike; median and p95 over
// frames x repeats per size. Bytes: the mean per frame. Lossy rows also give the PSNR of the decoded
// frame over black against the frame over black (0..255).
// Every lossless variant is decoded once per frame and checked equal to to_rgba8.
// Run pinned: taskset -c 1 build/bin/bench_encode. Writes results/bench/encode.{json,md}.
#include "bench_paths.h"
#include <spng.h>
#include <turbojpeg.h>
#include <webp/decode.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <ctime>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "io/image_encoders.h"
#include "io/image_io.h"
#include "render/renderer.h"
#include "transfer/transfer_function.h"
#include "io/volume_io.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

using Clock = std::chrono::steady_clock;

// Milliseconds now on the chosen clock: the thread's CPU time (the default: on a shared machine the
// slices other processes take do not count) or wall time (steady_clock).
bool g_cpu_clock = true;
double now_ms() {
  if (g_cpu_clock) {
    timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
  }
  return std::chrono::duration<double, std::milli>(Clock::now().time_since_epoch()).count();
}
using Bytes = std::vector<unsigned char>;

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const double at = q * (v.size() - 1);
  const size_t lo = static_cast<size_t>(at), hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (at - lo) * (v[hi] - v[lo]);
}

using sw::bench::repo_root;

// Frames
struct Frame {
  std::string dataset;
  int size = 0;                 // square side, pixels
  double azimuth = 0, elevation = 0;
  sw::Image img;
  std::vector<uint8_t> rgba8;   // to_rgba8(img): what lossless encoders must return
  std::vector<uint8_t> over_black;  // RGB over black, JPEG's reference
};

// Variants
enum class Kind { lossless, lossy_rgb, lossy_rgba };
struct Variant {
  std::string name;             // table row
  std::string format;           // png | jpeg | webp
  std::string library;          // who encodes
  std::string setting;          // level, filter, quality
  bool baseline = false;        // the previous encoder (OpenImageIO)
  Kind kind = Kind::lossless;
  std::function<Bytes(const sw::Image&)> encode;  // float image -> bytes, conversion included
};

std::vector<Variant> variants() {
  using namespace sw;
  std::vector<Variant> v;
  auto rgba8 = [](const Image& img) {
    thread_local std::vector<uint8_t> b;
    b.resize(img.rgba.size());
    to_rgba8(img, b.data());
    return b.data();
  };
  auto rgbx8 = [](const Image& img) {
    thread_local std::vector<uint8_t> b;
    b.resize(img.rgba.size());
    quantize_over_black(img, b.data());
    return b.data();
  };
  v.push_back({"png oiio zlib 2 (previous)", "png", "OpenImageIO/libpng", "zlib 2", true, Kind::lossless,
               [](const Image& img) { return encode_image_oiio(img, ImageFormat::png, 90, 2); }});
  for (int level : {1, 2, 4, 6})
    for (PngFilter f : {PngFilter::up, PngFilter::paeth}) {
      const std::string s = "level " + std::to_string(level) + " " + png_filter_name(f);
      v.push_back({"png libdeflate " + s, "png", "libdeflate (ours)", s, false, Kind::lossless,
                   [=](const Image& img) { return png_encode_deflate(rgba8(img), img.width, img.height, PngOptions{level, f}); }});
    }
  for (PngFilter f : {PngFilter::none, PngFilter::sub, PngFilter::adaptive}) {
    const std::string s = std::string("level 1 ") + png_filter_name(f);
    v.push_back({"png libdeflate " + s, "png", "libdeflate (ours)", s, false, Kind::lossless,
                 [=](const Image& img) { return png_encode_deflate(rgba8(img), img.width, img.height, PngOptions{1, f}); }});
  }
  for (PngFilter f : {PngFilter::up, PngFilter::sub, PngFilter::paeth, PngFilter::adaptive}) {
    const std::string s = png_filter_name(f);
    v.push_back({"png runs " + s, "png", "deflate_runs (ours)", s, false, Kind::lossless, [=](const Image& img) {
                   return png_encode_deflate(rgba8(img), img.width, img.height, PngOptions{1, f, PngDeflate::runs});
                 }});
  }
  for (int level : {1, 2})
    v.push_back({"png libspng zlib " + std::to_string(level), "png", "libspng", "zlib " + std::to_string(level), false,
                 Kind::lossless, [=](const Image& img) { return png_encode_spng(rgba8(img), img.width, img.height, level); }});
  for (int q : {80, 90}) {
    v.push_back({"jpeg oiio q" + std::to_string(q) + " (previous)", "jpeg", "OpenImageIO/libjpeg", "q" + std::to_string(q),
                 true, Kind::lossy_rgb, [=](const Image& img) { return encode_image_oiio(img, ImageFormat::jpeg, q); }});
    v.push_back({"jpeg turbojpeg q" + std::to_string(q), "jpeg", "TurboJPEG", "q" + std::to_string(q), false,
                 Kind::lossy_rgb, [=](const Image& img) { return jpeg_encode_turbo(rgbx8(img), img.width, img.height, q); }});
  }
  for (int method : {0, 4}) {
    const std::string s = "q80 method " + std::to_string(method);
    v.push_back({"webp lossy " + s, "webp", "libwebp", s, false, Kind::lossy_rgba, [=](const Image& img) {
                   WebpOptions o;
                   o.quality = 80, o.method = method;
                   return webp_encode(rgba8(img), img.width, img.height, o);
                 }});
  }
  for (auto [method, effort] : {std::pair{0, 0}, std::pair{1, 25}}) {
    const std::string s = "method " + std::to_string(method) + " effort " + std::to_string(effort);
    v.push_back({"webp lossless " + s, "webp", "libwebp", "lossless " + s, false, Kind::lossless, [=](const Image& img) {
                   WebpOptions o;
                   o.lossless = true, o.method = method, o.quality = static_cast<float>(effort);
                   return webp_encode(rgba8(img), img.width, img.height, o);
                 }});
  }
  return v;
}

// Decoders (checks and PSNR)
std::vector<uint8_t> decode_rgba(const Variant& v, const Bytes& b, int* ok_w) {
  std::vector<uint8_t> out;
  if (v.format == "png") {
    spng_ctx* ctx = spng_ctx_new(0);
    size_t size = 0;
    if (!spng_set_png_buffer(ctx, b.data(), b.size()) && !spng_decoded_image_size(ctx, SPNG_FMT_RGBA8, &size)) {
      out.resize(size);
      if (spng_decode_image(ctx, out.data(), size, SPNG_FMT_RGBA8, 0)) out.clear();
    }
    spng_ctx_free(ctx);
  } else if (v.format == "webp") {
    int w = 0, h = 0;
    uint8_t* p = WebPDecodeRGBA(b.data(), b.size(), &w, &h);
    if (p) out.assign(p, p + size_t(w) * h * 4), WebPFree(p);
    *ok_w = w;
  } else {
    tjhandle d = tjInitDecompress();
    int w = 0, h = 0, ss = 0, cs = 0;
    if (!tjDecompressHeader3(d, b.data(), b.size(), &w, &h, &ss, &cs)) {
      out.resize(size_t(w) * h * 4);
      if (tjDecompress2(d, b.data(), b.size(), out.data(), w, 0, h, TJPF_RGBA, 0)) out.clear();
    }
    tjDestroy(d);
  }
  return out;
}

// PSNR (dB, 0..255) of the decoded frame over black against the frame over black.
double psnr_over_black(const Variant& v, const std::vector<uint8_t>& rgba, const Frame& f) {
  double se = 0;
  const size_t n = f.over_black.size() / 3;
  for (size_t p = 0; p < n; ++p)
    for (int c = 0; c < 3; ++c) {
      double got = rgba[4 * p + c];
      if (v.kind == Kind::lossy_rgba) got = std::round(got * rgba[4 * p + 3] / 255.0);  // straight -> over black
      const double d = got - f.over_black[3 * p + c];
      se += d * d;
    }
  return se == 0 ? 99.0 : 10 * std::log10(255.0 * 255.0 / (se / (3.0 * n)));
}

struct Result {
  std::vector<double> ms;       // every timed encode
  std::vector<double> bytes;    // per frame
  std::vector<double> psnr;     // per frame, lossy only
  bool exact = true;            // lossless: every frame decoded equal to to_rgba8
};

std::string fmt(const char* f, double x) {
  char b[64];
  std::snprintf(b, sizeof b, f, x);
  return b;
}

}  // namespace

int main(int argc, char** argv) {
  const fs::path root = repo_root();
  std::string shared = (root / ".." / "shared" / "data").string();
  std::string out_dir = (root / "results" / "bench").string();
  int repeats = 15;
  std::vector<int> sizes = {256, 512};
  CLI::App app{"bench_encode: frame encoders side by side on rendered frames (run pinned: taskset -c 1)"};
  app.add_option("--shared-data", shared, "folder with mrbrain.json")->capture_default_str();
  app.add_option("--out", out_dir, "where encode.json and encode.md go")->capture_default_str();
  app.add_option("--repeats", repeats, "timed encodes per frame and variant")->capture_default_str()->check(CLI::Range(1, 1000));
  app.add_option("--sizes", sizes, "square frame sides")->capture_default_str();
  std::string only;
  app.add_option("--only", only, "run only the variants whose name contains this (profiling)");
  std::string clock = "cpu";
  app.add_option("--clock", clock, "cpu: the thread's CPU time (other processes' slices excluded); wall: steady_clock")
      ->capture_default_str()->check(CLI::IsMember({"cpu", "wall"}));
  CLI11_PARSE(app, argc, argv);
  g_cpu_clock = clock == "cpu";

  // Render the frames.
  struct Source {
    std::string name, path, preset;
  };
  const std::vector<Source> sources = {{"cthead", (root / "data" / "cthead.json").string(), "ct-bone"},
                                       {"mrbrain", (fs::path(shared) / "mrbrain.json").string(), "mr-brain"}};
  const std::vector<std::pair<double, double>> views = {{30, 20}, {120, -15}, {250, 60}};
  std::vector<Frame> frames;
  for (const Source& s : sources) {
    auto vol = std::make_shared<const sw::Volume>(sw::load_volume(s.path));
    sw::Renderer r(vol);
    r.set_transfer_function(sw::preset(s.preset));
    for (int size : sizes)
      for (auto [az, el] : views) {
        sw::View view;
        view.azimuth = az, view.elevation = el, view.width = view.height = size;
        Frame f{s.name, size, az, el, r.render(view, sw::RenderOptions{}), {}, {}};
        f.rgba8 = sw::to_rgba8(f.img);
        for (size_t p = 0; p < f.img.rgba.size(); p += 4)
          for (int c = 0; c < 3; ++c)
            f.over_black.push_back(static_cast<uint8_t>(std::lround(std::clamp(f.img.rgba[p + c], 0.0f, 1.0f) * 255.0f)));
        frames.push_back(std::move(f));
      }
  }
  std::printf("%zu frames (%zu data sets x %zu sizes x %zu views), %d repeats\n", frames.size(), sources.size(),
              sizes.size(), views.size(), repeats);

  std::vector<Variant> vs = variants();
  if (!only.empty())
    vs.erase(std::remove_if(vs.begin(), vs.end(), [&](const Variant& v) { return v.name.find(only) == std::string::npos; }),
             vs.end());
  // results[variant][size]
  std::vector<std::map<int, Result>> results(vs.size());
  // Checks, bytes and quality once per frame (also the warm-up: compressor handles, tables, caches).
  for (const Frame& f : frames)
    for (size_t k = 0; k < vs.size(); ++k) {
      const Bytes b = vs[k].encode(f.img);
      Result& r = results[k][f.size];
      r.bytes.push_back(static_cast<double>(b.size()));
      int w = f.size;
      const std::vector<uint8_t> dec = decode_rgba(vs[k], b, &w);
      if (vs[k].kind == Kind::lossless) r.exact = r.exact && dec == f.rgba8;
      else if (dec.size() == f.rgba8.size()) r.psnr.push_back(psnr_over_black(vs[k], dec, f));
      else r.psnr.push_back(0);
    }
  // Conversion alone, for reference.
  std::map<int, std::vector<double>> conv_rgba, conv_rgbx;
  std::vector<uint8_t> scratch;
  for (int rep = 0; rep < repeats; ++rep)
    for (const Frame& f : frames) {
      scratch.resize(f.img.rgba.size());
      const double t0 = now_ms();
      sw::to_rgba8(f.img, scratch.data());
      const double t1 = now_ms();
      sw::quantize_over_black(f.img, scratch.data());
      const double t2 = now_ms();
      conv_rgba[f.size].push_back(t1 - t0);
      conv_rgbx[f.size].push_back(t2 - t1);
      for (size_t k = 0; k < vs.size(); ++k) {
        const double t = now_ms();
        const Bytes b = vs[k].encode(f.img);
        results[k][f.size].ms.push_back(now_ms() - t);
        if (b.empty()) std::fprintf(stderr, "empty output from %s\n", vs[k].name.c_str());
      }
    }

  // Tables
  json j;
  j["frames"] = json::array();
  for (const Frame& f : frames)
    j["frames"].push_back({{"dataset", f.dataset}, {"size", f.size}, {"azimuth", f.azimuth}, {"elevation", f.elevation}});
  j["repeats"] = repeats;
  j["timing"] = "ms per frame from the float image (8-bit conversion included), one core; median and p95 over frames x repeats";
  j["clock"] = g_cpu_clock ? "thread CPU time" : "wall time";
  j["psnr"] = "dB of the decoded frame over black against the frame over black (0..255), mean over frames";
  j["variants"] = json::array();
  std::ostringstream md;
  md << "# Frame encoders, measured\n\n"
     << "`taskset -c 1 build/bin/bench_encode` (mpi_backend/bench/bench_encode.cpp) on " << frames.size()
     << " rendered frames: CThead (ct-bone) and the MR brain (mr-brain), 3 views each, transparent background, "
     << "per size; " << repeats << " timed encodes per frame and variant, interleaved. Time ("
     << (g_cpu_clock ? "the thread's CPU time, so that other processes' slices on a shared core do not count"
                     : "wall time") << ") is what rank 0 pays, "
     << "from the float image to the bytes (the 8-bit conversion included: to_rgba8 "
     << fmt("%.2f", quantile(conv_rgba[sizes.back()], 0.5)) << " ms, quantize_over_black "
     << fmt("%.2f", quantile(conv_rgbx[sizes.back()], 0.5)) << " ms at " << sizes.back() << "x" << sizes.back()
     << "). Bytes: mean per frame. PSNR (lossy): the decoded frame over black against the frame over black, "
     << "dB, mean over frames. Exact (lossless): every frame decoded equal to to_rgba8.\n\n";
  for (int size : sizes) {
    md << "## " << size << "x" << size << "\n\n"
       << "| encoder | median ms | p95 ms | bytes/frame | ratio to raw RGBA | PSNR dB / exact |\n"
       << "|---|---:|---:|---:|---:|---|\n";
    std::printf("\n%dx%d%-38s %9s %9s %11s %7s %s\n", size, size, "", "median ms", "p95 ms", "bytes", "ratio", "PSNR/exact");
    for (size_t k = 0; k < vs.size(); ++k) {
      const Result& r = results[k][size];
      const double med = quantile(r.ms, 0.5), p95 = quantile(r.ms, 0.95);
      double bytes = 0;
      for (double b : r.bytes) bytes += b;
      bytes /= std::max<size_t>(1, r.bytes.size());
      double psnr = 0;
      for (double p : r.psnr) psnr += p;
      psnr /= std::max<size_t>(1, r.psnr.size());
      const double ratio = bytes / (4.0 * size * size);
      const std::string q = vs[k].kind == Kind::lossless ? (r.exact ? "exact" : "NOT EXACT") : fmt("%.1f", psnr);
      std::printf("  %-44s %9.2f %9.2f %11.0f %7.3f %s\n", vs[k].name.c_str(), med, p95, bytes, ratio, q.c_str());
      md << "| " << vs[k].name << " | " << fmt("%.2f", med) << " | " << fmt("%.2f", p95) << " | " << fmt("%.0f", bytes)
         << " | " << fmt("%.3f", ratio) << " | " << q << " |\n";
      json row = {{"name", vs[k].name}, {"format", vs[k].format}, {"library", vs[k].library},
                  {"setting", vs[k].setting}, {"previous", vs[k].baseline}, {"size", size},
                  {"median_ms", med}, {"p95_ms", p95}, {"bytes_per_frame", bytes}, {"ratio_to_raw", ratio}};
      if (vs[k].kind == Kind::lossless) row["exact"] = r.exact;
      else row["psnr_db"] = psnr;
      j["variants"].push_back(row);
    }
    md << "\n";
  }
  j["conversion_ms"] = json::object();
  for (int size : sizes)
    j["conversion_ms"][std::to_string(size)] = {{"to_rgba8", quantile(conv_rgba[size], 0.5)},
                                                {"quantize_over_black", quantile(conv_rgbx[size], 0.5)}};
  fs::create_directories(out_dir);
  std::ofstream(fs::path(out_dir) / "encode.json") << j.dump(2) << "\n";
  // The choice and its reasons are kept by hand below the figures (results/bench/encode.md, after
  // the marker): the file is rewritten up to it and what follows survives a rerun.
  const fs::path md_path = fs::path(out_dir) / "encode.md";
  const std::string marker = "<!-- choice: kept by hand, bench_encode rewrites everything above -->";
  std::string kept = "\n" + marker + "\n\n## Choice\n\n(not written yet)\n";
  if (std::ifstream in{md_path}) {
    std::stringstream s;
    s << in.rdbuf();
    const std::string old = s.str();
    const size_t at = old.find(marker);
    if (at != std::string::npos) kept = "\n" + old.substr(at);
  }
  std::ofstream(md_path) << md.str() << kept;
  std::printf("\nwrote %s and %s\n", (fs::path(out_dir) / "encode.json").c_str(), md_path.c_str());
  return 0;
}
