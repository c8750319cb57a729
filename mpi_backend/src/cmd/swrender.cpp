// swrender.cpp: command-line shear-warp renderer (one view or an orbit) with per-stage timings.
#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "io/image_io.h"
#ifdef SW_HAVE_MPI
#include <filesystem>
#include <fstream>

#include "comm/mpi_comm.h"
#include "engine/engine.h"
#endif
#include "io/volume_io.h"
#include "protocol/protocol.h"
#include "render/interpolated_slices.h"
#include "render/renderer.h"

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

// "WxH" -> width, height; throws CLI::ValidationError naming the flag.
void parse_size(const std::string& s, int* w, int* h) {
  int a = 0, b = 0;
  char x = 0, extra = 0;
  std::istringstream in(s);
  if (!(in >> a >> x >> b) || (x != 'x' && x != 'X') || (in >> extra))
    throw CLI::ValidationError("--size", "expected WxH, e.g. 512x512, got '" + s + "'");
  *w = a;
  *h = b;
}

// "r,g,b" in [0,1] or "none".
std::optional<sw::Vec3> parse_background(const std::string& s) {
  if (s == "none") return std::nullopt;
  double r, g, b;
  char c1, c2;
  std::istringstream in(s);
  if (!(in >> r >> c1 >> g >> c2 >> b) || c1 != ',' || c2 != ',' || r < 0 || r > 1 || g < 0 || g > 1 || b < 0 || b > 1)
    throw CLI::ValidationError("--background", "expected r,g,b with each in [0,1], or none; got '" + s + "'");
  return sw::Vec3{r, g, b};
}

// --crop x0,y0,z0,x1,y1,z1 and --clip nx,ny,nz,d (repeated) as the protocol's "crop" and
// "clip_planes", so the request parser checks them (and the MPI path sends them as they are).
nlohmann::json crop_clip_json(const std::string& crop, const std::vector<std::string>& clips) {
  auto numbers = [](const std::string& s, size_t n, const char* flag, const char* form) {
    std::vector<double> v;
    std::istringstream in(s);
    std::string part;
    while (std::getline(in, part, ',')) {
      size_t used = 0;
      double x = 0;
      try {
        x = std::stod(part, &used);
      } catch (const std::exception&) {
        used = 0;
      }
      if (used == 0 || used != part.size()) throw CLI::ValidationError(flag, std::string("expected ") + form + "; got '" + s + "'");
      v.push_back(x);
    }
    if (v.size() != n) throw CLI::ValidationError(flag, std::string("expected ") + form + "; got '" + s + "'");
    return v;
  };
  nlohmann::json j = nlohmann::json::object();
  if (!crop.empty()) {
    const std::vector<double> c = numbers(crop, 6, "--crop", "x0,y0,z0,x1,y1,z1 in [0,1]");
    j["crop"] = {{"min", {c[0], c[1], c[2]}}, {"max", {c[3], c[4], c[5]}}};
  }
  if (!clips.empty()) {
    j["clip_planes"] = nlohmann::json::array();
    for (const std::string& s : clips) {
      const std::vector<double> p = numbers(s, 4, "--clip", "nx,ny,nz,offset");
      j["clip_planes"].push_back({{"normal", {p[0], p[1], p[2]}}, {"offset", p[3]}});
    }
  }
  return j;
}

// Output path of view n of an orbit: out.png -> out_007.png.
std::string orbit_path(const std::string& out, int n, int count) {
  if (count <= 1) return out;
  auto dot = out.find_last_of('.');
  char num[16];
  std::snprintf(num, sizeof num, "_%03d", n);
  return dot == std::string::npos ? out + num : out.substr(0, dot) + num + out.substr(dot);
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

#ifdef SW_HAVE_MPI
// The same views through the distributed engine: every rank runs this; rank 0
// writes the images and prints. The request is the wire protocol's, so this
// exercises exactly what swpool serves.
int run_parallel(const std::string& dataset, const std::string& out, const std::string& tf_name,
                 const std::string& size, const std::string& shading, const std::string& background, int orbit,
                 const std::string& orbit_axis, int jpeg_quality, const sw::View& view, const sw::RenderOptions& opt,
                 const std::string& method, const std::string& grid, bool json, const nlohmann::json& crop_clip) {
  sw::MpiSession mpi(nullptr, nullptr);
  auto comm = sw::MpiComm::world();
  const bool root = comm->rank() == 0;
  try {
    namespace fs = std::filesystem;
    sw::EngineSettings settings;
    settings.catalog.dirs = {fs::path(dataset).parent_path().empty() ? "." : fs::path(dataset).parent_path().string()};
    sw::Engine engine(*comm, settings);
    int w = 0, h = 0;
    parse_size(size, &w, &h);
    nlohmann::json req = {{"v", 1}, {"type", "render"}, {"dataset", fs::path(dataset).stem().string()},
                          {"width", w}, {"height", h}, {"method", method},
                          {"quality", {{"ert", opt.ert_threshold}, {"min_opacity", opt.min_opacity},
                                       {"slice_samples", opt.slice_samples}}},
                          {"jpeg_quality", jpeg_quality}};
    if (fs::exists(tf_name)) {
      req["transfer_function"] = sw::transfer_function_to_json(sw::load_transfer_function(tf_name));
    } else {
      req["transfer_function"] = tf_name;
    }
    if (shading != "auto") req["shading"] = shading == "on";
    req["blend"] = sw::blend_mode_name(opt.blend);
    req.update(crop_clip);
    auto bg = parse_background(background);
    if (bg) req["background"] = {bg->x, bg->y, bg->z};
    if (!grid.empty()) {
      int pv = 0, ph = 0;
      parse_size(grid, &pv, &ph);
      req["grid"] = {pv, ph};
    }
    const sw::ImageFormat fmt = sw::format_from_path(out);
    req["format"] = fmt == sw::ImageFormat::tiff_float ? "float" : sw::format_wire_name(fmt);
    nlohmann::json report = {{"dataset", dataset}, {"ranks", comm->size()}, {"method", method},
                             {"views", nlohmann::json::array()}};
    std::vector<double> frame_ms;
    for (int n = 0; n < orbit; ++n) {
      double step = 360.0 * n / orbit;
      req["view"] = {{"azimuth", view.azimuth + (orbit_axis == "y" ? step : 0)},
                     {"elevation", view.elevation + (orbit_axis == "x" ? step : 0)},
                     {"roll", view.roll},
                     {"zoom", view.zoom}};
      sw::Request r = sw::parse_request(req, comm->size());
      sw::Reply reply = engine.handle(r);
      if (!root) continue;
      if (!reply.header.value("ok", false)) {
        std::fprintf(stderr, "swrender: error: %s\n", reply.header["error"]["message"].get<std::string>().c_str());
        return 2;
      }
      std::string path = orbit_path(out, n, orbit);
      if (fmt == sw::ImageFormat::tiff_float) {
        // The float reply is raw straight-alpha RGBA: wrap it in a TIFF.
        sw::Image img(w, h);
        const float* px = reinterpret_cast<const float*>(reply.payload.data());
        for (size_t p = 0; p < img.rgba.size(); p += 4) {
          for (int c = 0; c < 3; ++c) img.rgba[p + c] = px[p + c] * px[p + 3];
          img.rgba[p + 3] = px[p + 3];
        }
        sw::write_image(img, path);
      } else {
        std::ofstream f(path, std::ios::binary);
        f.write(reinterpret_cast<const char*>(reply.payload.data()), static_cast<std::streamsize>(reply.payload.size()));
      }
      nlohmann::json jv = reply.header;
      jv["out"] = path;
      report["views"].push_back(jv);
      const auto& t = reply.header["timings_ms"];
      frame_ms.push_back(t["total"].get<double>());
      if (!json)
        std::printf("view %d %s ranks=%d repartition %.2f ms (%s, %lld bytes), render %.2f ms, composite %.2f ms, "
                    "warp %.2f ms, encode %.2f ms, total %.2f ms, voxels composited %lld -> %s\n",
                    n, method.c_str(), comm->size(), t["repartition"].get<double>(),
                    reply.header["repartitioned"].get<bool>() ? "moved" : "kept",
                    reply.header["bytes_moved"].get<long long>(), t["render"].get<double>(),
                    t["composite"].get<double>(), t["warp"].get<double>(), t["encode"].get<double>(),
                    t["total"].get<double>(), reply.header["voxels_composited"].get<long long>(), path.c_str());
    }
    if (root) {
      report["median_total_ms"] = median(frame_ms);
      if (json) std::cout << report.dump(2) << "\n";
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "swrender: error (rank %d): %s\n", comm->rank(), e.what());
    return 2;
  }
  return 0;
}
#endif

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"swrender: shear-warp volume renderer (Lacroute & Levoy factorization), one view or an orbit"};
  std::string dataset, out, tf_name = "linear-grey", size = "512x512", shading = "auto", background = "0,0,0";
  std::string orbit_axis = "y";
  sw::View view;
  sw::RenderOptions opt;
  int orbit = 1, jpeg_quality = 90;
  bool json = false;
  app.add_option("dataset", dataset, "volume: JSON sidecar (raw data) or NRRD file")->required();
  app.add_option("--azimuth", view.azimuth, "degrees, right-hand about world +y (applied first)");
  app.add_option("--elevation", view.elevation, "degrees, right-hand about world +x");
  app.add_option("--roll", view.roll, "degrees, right-hand about world +z (applied last)");
  app.add_option("--zoom", view.zoom, "magnification; at 1 the shorter side spans sqrt(2) x the largest extent")
      ->check(CLI::Range(1e-3, 1000.0));
  app.add_option("--size", size, "output WxH pixels, each 1..8192")->capture_default_str();
  app.add_option("--tf", tf_name, "transfer function: preset name or JSON file (presets: " + [] {
    std::string s;
    for (auto& n : sw::preset_names()) s += (s.empty() ? "" : ", ") + n;
    return s;
  }() + ")")->capture_default_str();
  app.add_option("--shading", shading, "on | off | auto (auto: as the transfer function says)")
      ->check(CLI::IsMember({"on", "off", "auto"}))
      ->capture_default_str();
  std::string blend = "composite";
  app.add_option("--blend", blend,
                 "how samples along a ray combine: composite (over), mip / minip (largest / smallest value, then "
                 "classified), average (mean value, then classified)")
      ->check(CLI::IsMember(sw::blend_mode_names()))
      ->capture_default_str();
  app.add_option("--ert", opt.ert_threshold, "early ray termination opacity threshold in (0, 1]; 1 = exact")
      ->check(CLI::Range(1e-6, 1.0))
      ->capture_default_str();
  app.add_option("--min-opacity", opt.min_opacity,
                 "voxels with opacity at or below this are skipped as transparent, [0, 1); 0 = exact")
      ->check(CLI::Range(0.0, 0.999999))
      ->capture_default_str();
  app.add_option("--slice-samples", opt.slice_samples,
                 "samples per voxel slice along the coarsest axis: n - 1 interpolated slices between voxel slices "
                 "(capped at coarse / smallest spacing; docs/quality.md); 1 = voxel slices only")
      ->check(CLI::Range(1, sw::kMaxSliceSamples))
      ->capture_default_str();
  std::string classification = "pre";
  app.add_option("--classification", classification,
                 "pre: classify voxels, then resample (the service's way); post: resample values, then classify "
                 "each sample (serial only; composite blend without gradient opacity, otherwise pre; slower, fewer artifacts: "
                 "docs/quality.md)")
      ->check(CLI::IsMember({"pre", "post"}))
      ->capture_default_str();
  app.add_option("--background", background, "r,g,b in [0,1] under the volume, or none for a transparent PNG")
      ->capture_default_str();
  app.add_option("--orbit", orbit, "render N views evenly spaced over 360 degrees (files out_000.png ...)")
      ->check(CLI::Range(1, 100000));
  app.add_option("--orbit-axis", orbit_axis, "orbit about y (azimuth steps) or x (elevation steps)")
      ->check(CLI::IsMember({"x", "y"}));
  app.add_option("--jpeg-quality", jpeg_quality, "JPEG quality 1..100")->check(CLI::Range(1, 100));
  app.add_option("--out", out, "output file: .png/.jpg (8-bit) or .tif (float RGBA); format from the extension")
      ->required();
  app.add_flag("--json", json, "print timings and counters as one JSON object");
  std::string method, grid;
  app.add_option("--method", method,
                 "render through the MPI rank engine (run under mpirun -np P): " +
                     sw::joined_names(sw::partition_method_choices()));
  app.add_option("--grid", grid, "Pv x Ph processor grid for 2d methods, e.g. 2x4 (product = ranks)");
  std::string crop;
  std::vector<std::string> clips;
  app.add_option("--crop", crop, "crop box x0,y0,z0,x1,y1,z1: normalized data coordinates (0..1 along the data's axes)");
  app.add_option("--clip", clips, "clip plane nx,ny,nz,offset (repeat, at most 6): removes normal . (p - centre) > "
                                  "offset, physical units from the volume's centre")
      ->take_all();
  CLI11_PARSE(app, argc, argv);
  nlohmann::json crop_clip;
  try {
    crop_clip = crop_clip_json(crop, clips);
    sw::parse_crop_clip(crop_clip, &opt.crop, &opt.clip_planes);
  } catch (const CLI::Error& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "swrender: %s\n", e.what());
    return 2;
  }
  opt.blend = sw::blend_mode_from_name(blend);
  opt.classification = classification == "post" ? sw::Classification::post : sw::Classification::pre;
  if (opt.classification == sw::Classification::post && !method.empty()) {
    std::fprintf(stderr, "swrender: --classification post is serial only (not with --method)\n");
    return 2;
  }
#ifdef SW_HAVE_MPI
  if (!method.empty())
    return run_parallel(dataset, out, tf_name, size, shading, background, orbit, orbit_axis, jpeg_quality, view, opt,
                        method, grid, json, crop_clip);
#else
  if (!method.empty()) {
    std::fprintf(stderr, "swrender: built without MPI; --method is not available\n");
    return 2;
  }
#endif

  try {
    parse_size(size, &view.width, &view.height);
    opt.background = parse_background(background);
    if (shading != "auto") opt.shading = shading == "on";
    sw::format_from_path(out);  // fail before the work if the extension is wrong
    sw::validate_view(view);

    auto t0 = Clock::now();
    auto volume = std::make_shared<sw::Volume>(sw::load_volume(dataset));
    double load_ms = ms_since(t0);
    sw::Renderer renderer(volume);
    renderer.set_transfer_function(sw::load_transfer_function(tf_name));

    nlohmann::json report;
    report["dataset"] = dataset;
    report["dims"] = volume->dims;
    report["spacing"] = {volume->spacing.x, volume->spacing.y, volume->spacing.z};
    report["transfer_function"] = tf_name;
    report["blend"] = blend;
    report["load_ms"] = load_ms;
    report["views"] = nlohmann::json::array();
    std::vector<double> frame_ms;
    if (!json)
      std::printf("load %.1f ms: %s %dx%dx%d\n", load_ms, volume->name.c_str(), volume->dims[0], volume->dims[1],
                  volume->dims[2]);
    for (int n = 0; n < orbit; ++n) {
      sw::View v = view;
      double step = 360.0 * n / orbit;
      if (orbit_axis == "y") v.azimuth = view.azimuth + step;
      else v.elevation = view.elevation + step;
      sw::RenderStats st;
      sw::Image img = renderer.render(v, opt, &st);
      auto tw = Clock::now();
      std::string path = orbit_path(out, n, orbit);
      sw::write_image(img, path, jpeg_quality);
      double write_ms = ms_since(tw);
      frame_ms.push_back(st.composite_ms + st.warp_ms);
      nlohmann::json jv = {{"azimuth", v.azimuth}, {"elevation", v.elevation}, {"roll", v.roll},
                           {"classify_ms", st.classify_ms}, {"encode_ms", st.encode_ms},
                           {"composite_ms", st.composite_ms}, {"warp_ms", st.warp_ms}, {"write_ms", write_ms},
                           {"voxels_composited", st.voxels_composited},
                           {"pixels_skipped_opaque", st.pixels_skipped_opaque},
                           {"principal_axis", std::string(1, "xyz"[st.principal_axis])},
                           {"intermediate", {st.inter_width, st.inter_height}}, {"out", path}};
      report["views"].push_back(jv);
      if (!json)
        std::printf("view %d az=%.1f el=%.1f axis=%c classify %.1f ms, encode %.1f ms, composite %.2f ms, warp %.2f ms, "
                    "write %.1f ms, voxels composited %llu -> %s\n",
                    n, v.azimuth, v.elevation, "xyz"[st.principal_axis], st.classify_ms, st.encode_ms,
                    st.composite_ms, st.warp_ms, write_ms, static_cast<unsigned long long>(st.voxels_composited),
                    path.c_str());
    }
    report["median_frame_ms"] = median(frame_ms);
    if (json) std::cout << report.dump(2) << "\n";
    else if (orbit > 1) std::printf("median composite+warp %.2f ms over %d views\n", median(frame_ms), orbit);
  } catch (const CLI::Error& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "swrender: error: %s\n", e.what());
    return 2;
  }
  return 0;
}
