// bench_classification.cpp: what the classification options cost (issue 12).
//
//  1. Classifying a volume through the data-only classes (the 4096 uniform ones, the code before
//     classes were placed for the TF) against classes placed for the TF, interleaved, on the
//     bunny (int16, 5082 values) and on CThead read as float; and with gradient opacity.
//  2. Through the engine on loopback ranks (replicated residency, P = 1 and 2, 256x256 raw): a frame
//     after a view change only, after a clip-plane move, after a crop change, after a TF change,
//     interleaved frame by frame, on CThead (exact classes) and the bunny (classes placed for the TF,
//     so a TF change reclassifies); stages from the reply (classify, render incl. encoding).
// Prints a table and writes results/bench/classification.json. Timings on a shared machine: medians.
#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <map>

#include "comm/loopback_comm.h"
#include "engine/engine.h"
#include "render/classification.h"
#include "transfer/transfer_function.h"
#include "io/volume_io.h"

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }
double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : (v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]));
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"bench_classification: cost of placed classes, gradient opacity, crop and clip changes"};
  std::string data = "../shared/data", out = "results/bench/classification.json";
  int rounds = 5;
  app.add_option("--data", data, "folder with bunny.json and cthead.json");
  app.add_option("--rounds", rounds, "interleaved rounds");
  app.add_option("--out", out, "JSON output");
  CLI11_PARSE(app, argc, argv);
  nlohmann::json report;

  // 1. Classification alone.
  sw::Volume bunny = sw::load_volume(data + "/bunny.json");
  sw::Volume ct_float = sw::load_volume(data + "/cthead.json");
  ct_float.dtype = sw::ScalarType::f32;  // the same values as float data: no exact integer classes
  struct Subject {
    const char* name;
    const sw::Volume* v;
    sw::TransferFunction tf;
  };
  sw::TransferFunction graded = sw::preset("ct-bone");
  graded.gradient_opacity = {{0, 0}, {0.05, 0}, {0.2, 1}, {1, 1}};
  const Subject subjects[] = {{"bunny int16, ct-bone", &bunny, sw::preset("ct-bone")},
                              {"cthead as float, ct-bone", &ct_float, sw::preset("ct-bone")},
                              {"cthead as float, ct-bone + gradient opacity", &ct_float, graded}};
  std::printf("%-46s %12s %12s %8s\n", "classification (whole volume, one core)", "uniform ms", "placed ms", "ratio");
  report["classification"] = nlohmann::json::array();
  for (const Subject& s : subjects) {
    const double gmax = sw::max_gradient_slab(*s.v, 0, s.v->dims[2], 0, s.v->dims[2]);
    std::vector<double> uniform, placed;
    for (int r = 0; r < rounds; ++r) {
      auto t0 = Clock::now();
      const sw::ClassQuantizer q0 = sw::make_quantizer(*s.v);
      std::vector<uint16_t> c0 = sw::quantize_volume(*s.v, q0);
      sw::build_classification_table(s.tf, *s.v, q0, false);
      uniform.push_back(ms_since(t0));
      t0 = Clock::now();
      const sw::ClassQuantizer q1 = sw::make_quantizer(*s.v, s.tf, gmax);
      std::vector<uint16_t> c1 = sw::quantize_volume(*s.v, q1);
      sw::build_classification_table(s.tf, *s.v, q1, false);
      placed.push_back(ms_since(t0));
    }
    const double a = median(uniform), b = median(placed);
    std::printf("%-46s %12.1f %12.1f %8.2f\n", s.name, a, b, b / a);
    report["classification"].push_back({{"subject", s.name}, {"uniform_ms", a}, {"placed_ms", b}, {"ratio", b / a},
                                        {"uniform_all", uniform}, {"placed_all", placed}});
  }

  // 2. Through the engine: what a crop or clip change costs against a view or TF change.
  report["engine"] = nlohmann::json::array();
  std::printf("\n%-8s %-10s %-18s %10s %10s %10s\n", "data", "engine P", "change", "total ms", "classify", "render");
  for (const std::string dataset : {"cthead", "bunny"})
  for (int P : {1, 2}) {
    std::map<std::string, std::vector<std::array<double, 3>>> got;  // change -> (total, classify, render)
    sw::run_loopback(P, [&](sw::Communicator& comm) {
      sw::EngineSettings s;
      s.catalog.dirs = {data};
      s.residency = sw::Residency::replicated;
      sw::Engine engine(comm, s);
      nlohmann::json req = {{"v", 1}, {"type", "render"}, {"dataset", dataset}, {"width", 256}, {"height", 256},
                            {"transfer_function", "ct-bone"}, {"format", "raw"}, {"view", {{"azimuth", 20}}}};
      engine.handle(sw::parse_request(req, P));  // load and classify
      double az = 20, offset = -20, crop = 0.6, edge = 0.35;
      for (int r = 0; r < 4 * rounds; ++r) {
        for (const char* change : {"view", "clip plane", "crop box", "transfer function"}) {
          const std::string c = change;
          if (c == "view") req["view"]["azimuth"] = az += 1;
          if (c == "clip plane") req["clip_planes"] = {{{"normal", {1, 0, 0.2}}, {"offset", offset += 1}}};
          if (c == "crop box") req["crop"] = {{"min", {0, 0, 0}}, {"max", {crop += 0.005, 1, 1}}};
          if (c == "transfer function")
            // A breakpoint moves (the bunny's placed classes move with it: a reclassification).
            req["transfer_function"] = {{"opacity", {{0, 0}, {edge += 0.001, 0}, {0.4, 0.6}, {1, 0.6}}}};
          sw::Reply rep = engine.handle(sw::parse_request(req, P));
          if (comm.rank() != 0) continue;
          const nlohmann::json& t = rep.header["timings_ms"];
          got[c].push_back({t.value("total", 0.0), t.value("classify", 0.0), t.value("render", 0.0)});
        }
      }
    });
    for (const auto& [change, rows] : got) {
      std::vector<double> total, classify, render;
      for (const auto& row : rows) total.push_back(row[0]), classify.push_back(row[1]), render.push_back(row[2]);
      std::printf("%-8s %-10d %-18s %10.2f %10.2f %10.2f\n", dataset.c_str(), P, change.c_str(), median(total),
                  median(classify), median(render));
      report["engine"].push_back({{"dataset", dataset}, {"P", P}, {"change", change}, {"total_ms", median(total)},
                                  {"classify_ms", median(classify)}, {"render_ms", median(render)},
                                  {"worst_total_ms", *std::max_element(total.begin(), total.end())}});
    }
  }
  std::ofstream(out) << report.dump(2) << "\n";
  std::printf("\nwrote %s\n", out.c_str());
  return 0;
}
