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

#include "render/image_io.h"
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
  app.add_option("--ert", opt.ert_threshold, "early ray termination opacity threshold in (0, 1]; 1 = exact")
      ->check(CLI::Range(1e-6, 1.0))
      ->capture_default_str();
  app.add_option("--min-opacity", opt.min_opacity,
                 "voxels with opacity at or below this are skipped as transparent, [0, 1); 0 = exact")
      ->check(CLI::Range(0.0, 0.999999))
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
  CLI11_PARSE(app, argc, argv);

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
