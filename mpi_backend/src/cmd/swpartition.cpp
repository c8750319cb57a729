// swpartition.cpp: prints one view's partition (modules, case, load metrics) for a data set, or an orbit's metrics.
//
//   swpartition DATASET --azimuth A --elevation E --ranks P --method M [--grid PvxPh] --json
//   swpartition DATASET --orbit 36 --method all --ranks-list 2,4,8,16,32 --json     (the report's input)
//   swpartition --dims 256x256x109 --spacing 1,1,1.54 ...                           (geometry only, no voxels)
//
// Non-transparent counts use the renderer's own classification (class table
// alpha > 0 with the transfer function of --tf, default a preset per data set).
#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "partition/column_cost.h"
#include "partition/metrics.h"
#include "partition/partition.h"
#include "partition/partition_json.h"
#include "render/classification.h"
#include "transfer/transfer_function.h"
#include "io/volume_io.h"
#include "view/factorization.h"
#include "view/view.h"

namespace {

// "AxB" or "AxBxC" -> integers; throws CLI::ValidationError naming the flag.
std::vector<int> parse_ints(const std::string& s, char sep, size_t count, const std::string& flag) {
  std::vector<int> out;
  std::stringstream in(s);
  std::string part;
  while (std::getline(in, part, sep)) {
    try {
      size_t used = 0;
      int v = std::stoi(part, &used);
      if (used != part.size() || v < 1) throw std::invalid_argument(part);
      out.push_back(v);
    } catch (const std::exception&) {
      throw CLI::ValidationError(flag, "expected positive integers separated by '" + std::string(1, sep) + "', got '" + s + "'");
    }
  }
  if (count && out.size() != count)
    throw CLI::ValidationError(flag, "expected " + std::to_string(count) + " values, got '" + s + "'");
  return out;
}

sw::Vec3 parse_spacing(const std::string& s) {
  double a, b, c;
  char c1, c2;
  std::istringstream in(s);
  if (!(in >> a >> c1 >> b >> c2 >> c) || c1 != ',' || c2 != ',' || !(a > 0 && b > 0 && c > 0))
    throw CLI::ValidationError("--spacing", "expected sx,sy,sz > 0, got '" + s + "'");
  return {a, b, c};
}

// A data set name (cthead) or a path; names are looked up in $SW_DATA_DIR, data/, ../shared/data.
std::string resolve_dataset(const std::string& d) {
  namespace fs = std::filesystem;
  if (fs::exists(d)) return d;
  std::vector<std::string> dirs;
  if (const char* env = std::getenv("SW_DATA_DIR")) dirs.push_back(env);
  dirs.insert(dirs.end(), {"data", "../shared/data", "../../shared/data"});
  for (const std::string& dir : dirs)
    for (const char* ext : {".json", ".nrrd", ".nhdr", ""}) {
      fs::path p = fs::path(dir) / (d + std::string(ext));
      if (fs::exists(p) && fs::is_regular_file(p)) return p.string();
    }
  throw std::runtime_error("data set '" + d + "' is neither a file nor a name in $SW_DATA_DIR, data/, ../shared/data");
}

// A sensible transfer function for each shared data set (linear-grey otherwise).
std::string default_tf(const std::string& name) {
  if (name.find("cthead") != std::string::npos) return "ct-bone";
  if (name.find("mrbrain") != std::string::npos) return "mr-brain";
  if (name.find("engine") != std::string::npos) return "engine";
  if (name.find("aneurism") != std::string::npos) return "aneurism-vessels";
  if (name.find("bunny") != std::string::npos) return "ct-bone";        // air sits just below 0.40
  if (name.find("bonsai") != std::string::npos) return "ct-soft-tissue";  // the tree is above 0.22
  return "linear-grey";
}

// 1 for every voxel the renderer would composite (class alpha > 0).
std::vector<uint8_t> nontransparent_mask(const sw::Volume& vol, const sw::TransferFunction& tf) {
  sw::ClassQuantizer q = sw::make_quantizer(vol);
  sw::ClassificationTable t = sw::build_classification_table(tf, vol, q, false);
  std::vector<uint8_t> mask(vol.data.size());
  for (size_t n = 0; n < vol.data.size(); ++n) mask[n] = t.alpha[q.index_of(vol.data[n])] > 0;
  return mask;
}

void print_text(const sw::Partition& p, const sw::PartitionMetrics& m) {
  std::printf("%s: %s, tan(theta) = %.4f, cut axis %s, grid %dx%d, compositing %s, intermediate %d along the cut x %d across\n",
              p.method.c_str(), sw::partition_case_name(p.pcase), p.tan_theta, sw::cut_axis_name(p.cut_axis),
              p.grid.rows, p.grid.cols, sw::compositing_name(p.compositing), p.extent, p.other_extent);
  std::printf("  rank row col  slices      strip        region_u     region_v       voxels   non-transp  order%s\n",
              "");
  for (const sw::Module& mod : p.modules) {
    std::printf("  %4d %3d %3d  [%4d,%4d)  [%4d,%4d)  [%4d,%4d)  [%4d,%4d)  %10lld %11lld  %5d%s%s\n", mod.rank,
                mod.row, mod.col, mod.slices.lo, mod.slices.hi, mod.strip.lo, mod.strip.hi, mod.region_u.lo,
                mod.region_u.hi, mod.region_v.lo, mod.region_v.hi, static_cast<long long>(mod.voxel_count),
                static_cast<long long>(mod.nontransparent_count), mod.front_to_back_order,
                mod.owns_final ? "  final" : "", mod.empty ? "  empty" : "");
  }
  std::printf("  max/mean voxels %.3f, max/mean non-transparent %.3f, overlap %lld px, bytes %lld (exchange %lld, gather %lld)\n",
              m.voxel_imbalance(), m.nontransparent_imbalance(), static_cast<long long>(m.overlap_pixels),
              static_cast<long long>(m.bytes()), static_cast<long long>(m.exchange_bytes),
              static_cast<long long>(m.gather_bytes));
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"swpartition: partition geometry of the parallel shear-warp methods (Lin-Yang-Chung) for one view"};
  std::string dataset, method = "1d", grid, cut_axis = "auto", tf_name, size = "256x256", dims_s, spacing_s = "1,1,1";
  std::string ranks_list;
  sw::View view;
  int ranks = 4, orbit = 0;
  bool json = false, brief = false;
  app.add_option("dataset", dataset, "volume: JSON sidecar, NRRD file, or a shared data set name (cthead, ...)");
  app.add_option("--dims", dims_s, "NXxNYxNZ: geometry only, no voxels (every voxel counts as non-transparent)");
  app.add_option("--spacing", spacing_s, "sx,sy,sz with --dims")->capture_default_str();
  app.add_option("--azimuth", view.azimuth, "degrees, right-hand about world +y (applied first)");
  app.add_option("--elevation", view.elevation, "degrees, right-hand about world +x");
  app.add_option("--roll", view.roll, "degrees, right-hand about world +z");
  app.add_option("--zoom", view.zoom, "magnification")->check(CLI::Range(1e-3, 1000.0));
  app.add_option("--size", size, "final image WxH pixels")->capture_default_str();
  app.add_option("--ranks,-P", ranks, "number of ranks P")->check(CLI::Range(1, 1 << 20))->capture_default_str();
  app.add_option("--ranks-list", ranks_list, "comma-separated rank counts (instead of --ranks), e.g. 2,4,8,16,32");
  app.add_option("--method,-m", method, "partition method, or 'all': " + [] {
    std::string s;
    for (auto& n : sw::partition_method_names()) s += (s.empty() ? "" : ", ") + n;
    return s;
  }())->capture_default_str();
  app.add_option("--grid", grid, "PvxPh processor grid for 2d methods (Pv slabs x Ph strips)");
  app.add_option("--cut-axis", cut_axis, "u | v | auto (the axis with the larger |shear|, ties v)")
      ->check(CLI::IsMember({"u", "v", "auto"}))
      ->capture_default_str();
  app.add_option("--tf", tf_name, "transfer function (preset or JSON) for the non-transparent counts; default per data set");
  app.add_option("--orbit", orbit, "N views, azimuth + 360 n / N: metrics only (the report's input)")
      ->check(CLI::Range(1, 100000));
  app.add_flag("--json", json, "print JSON");
  app.add_flag("--brief", brief, "JSON without the per-slice voxel ranges");
  CLI11_PARSE(app, argc, argv);

  try {
    std::vector<int> wh = parse_ints(size, 'x', 2, "--size");
    view.width = wh[0];
    view.height = wh[1];
    sw::validate_view(view);
    std::vector<int> rank_counts = ranks_list.empty() ? std::vector<int>{ranks} : parse_ints(ranks_list, ',', 0, "--ranks-list");
    std::vector<std::string> methods =
        method == "all" ? sw::partition_method_names() : std::vector<std::string>{method};
    for (const std::string& m : methods) sw::PartitionMethod::create(m);  // reject unknown names before the work

    // The volume (or just its geometry) and its non-transparent counts.
    std::array<int, 3> dims{0, 0, 0};
    sw::Vec3 spacing{1, 1, 1};
    std::unique_ptr<sw::CostProjections> proj;
    nlohmann::json head;
    if (!dims_s.empty()) {
      std::vector<int> d = parse_ints(dims_s, 'x', 3, "--dims");
      dims = {d[0], d[1], d[2]};
      spacing = parse_spacing(spacing_s);
      head["dataset"] = nullptr;
    } else {
      if (dataset.empty()) throw CLI::ValidationError("dataset", "give a data set or --dims");
      std::string path = resolve_dataset(dataset);
      sw::Volume vol = sw::load_volume(path);
      dims = vol.dims;
      spacing = vol.spacing;
      if (tf_name.empty()) tf_name = default_tf(vol.name.empty() ? path : vol.name);
      sw::TransferFunction tf = sw::load_transfer_function(tf_name);
      proj = std::make_unique<sw::CostProjections>(sw::cost_projections(nontransparent_mask(vol, tf), dims));
      head["dataset"] = vol.name.empty() ? dataset : vol.name;
      head["path"] = path;
      head["transfer_function"] = tf_name;
      head["nontransparent_voxels"] = proj->total;
    }
    head["dims"] = dims;
    head["spacing"] = {spacing.x, spacing.y, spacing.z};
    head["size"] = {view.width, view.height};

    sw::PartitionOptions base;
    base.cost = proj.get();
    if (cut_axis != "auto") base.cut_axis = cut_axis == "u" ? sw::CutAxis::u : sw::CutAxis::v;
    std::optional<sw::Grid> fixed_grid;
    if (!grid.empty()) {
      std::vector<int> g = parse_ints(grid, 'x', 2, "--grid");
      fixed_grid = sw::Grid{g[0], g[1]};
    }
    auto options_for = [&](const std::string& m, int P) {
      sw::PartitionOptions o = base;
      o.ranks = P;
      if (fixed_grid && m.rfind("2d", 0) == 0) o.grid = fixed_grid;
      return o;
    };
    auto factorization = [&](const sw::View& v) {
      return sw::factorize(sw::image_from_voxel(v, dims, spacing), dims, spacing);
    };

    if (orbit > 0) {
      // Metrics of every (view, method, P): the report's input.
      nlohmann::json out = head;
      out["elevation"] = view.elevation;
      out["orbit"] = orbit;
      out["views"] = nlohmann::json::array();
      for (int n = 0; n < orbit; ++n) {
        sw::View v = view;
        v.azimuth = view.azimuth + 360.0 * n / orbit;
        sw::ViewFactorization f = factorization(v);
        nlohmann::json jv = {{"azimuth", v.azimuth},
                             {"principal_axis", std::string(1, "xyz"[f.axis_k])},
                             {"shear", {f.shear_i, f.shear_j}},
                             {"intermediate", {f.inter_width, f.inter_height}},
                             {"results", nlohmann::json::array()}};
        for (int P : rank_counts)
          for (const std::string& m : methods) {
            sw::Partition p = sw::make_partition(m, f, options_for(m, P));
            nlohmann::json r = sw::metrics_to_json(sw::partition_metrics(p, f, v.width, v.height));
            r["method"] = m;
            r["case"] = sw::partition_case_name(p.pcase);
            r["grid"] = {p.grid.rows, p.grid.cols};
            r["tan_theta"] = p.tan_theta;
            r["cut_axis"] = sw::cut_axis_name(p.cut_axis);
            jv["results"].push_back(std::move(r));
          }
        out["views"].push_back(std::move(jv));
      }
      std::cout << (json ? out.dump(1) : out.dump(2)) << "\n";
      return 0;
    }

    sw::ViewFactorization f = factorization(view);
    nlohmann::json out = head;
    out["view"] = {{"azimuth", view.azimuth}, {"elevation", view.elevation}, {"roll", view.roll}, {"zoom", view.zoom}};
    out["factorization"] = {{"principal_axis", std::string(1, "xyz"[f.axis_k])},
                            {"axes_ijk", {std::string(1, "xyz"[f.axis_i]), std::string(1, "xyz"[f.axis_j]),
                                          std::string(1, "xyz"[f.axis_k])}},
                            {"dims_ijk", {f.ni, f.nj, f.nk}},
                            {"shear", {f.shear_i, f.shear_j}},
                            {"intermediate", {f.inter_width, f.inter_height}},
                            {"front_is_high_k", f.front_is_high_k}};
    out["partitions"] = nlohmann::json::array();
    if (!json)
      std::printf("%s %dx%dx%d, principal axis %c, shear (%.4f, %.4f), intermediate %dx%d\n",
                  head["dataset"].is_null() ? "geometry" : head["dataset"].get<std::string>().c_str(), dims[0],
                  dims[1], dims[2], "xyz"[f.axis_k], f.shear_i, f.shear_j, f.inter_width, f.inter_height);
    for (int P : rank_counts)
      for (const std::string& m : methods) {
        sw::Partition p = sw::make_partition(m, f, options_for(m, P));
        sw::PartitionMetrics met = sw::partition_metrics(p, f, view.width, view.height);
        if (json) {
          nlohmann::json jp = sw::partition_to_json(p, !brief);
          jp["metrics"] = sw::metrics_to_json(met);
          out["partitions"].push_back(std::move(jp));
        } else {
          print_text(p, met);
        }
      }
    if (json) std::cout << (out["partitions"].size() == 1 ? [&] {
      nlohmann::json one = out;  // one partition: its fields at the top level
      nlohmann::json p = one["partitions"][0];
      one.erase("partitions");
      for (auto it = p.begin(); it != p.end(); ++it) one[it.key()] = it.value();
      return one;
    }() : out).dump(1) << "\n";
  } catch (const CLI::Error& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "swpartition: error: %s\n", e.what());
    return 2;
  }
  return 0;
}
