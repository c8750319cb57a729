// bench_scaling.cpp: each rank's real work and its exact compositing traffic, per method, P and view
// (Lin-Yang-Chung sec. 5 on a 2-core machine: measurement plus a model, scripts/scaling_report.py).
//
// Per sample (a raw + JSON sidecar, e.g. scripts/paper_data.py's), view, method and P:
//   work     every rank's module rendered alone in this one process, module after module, the rounds
//            interleaved (--repeats rounds, median per rank). Thread CPU time is the figure the model
//            uses (less sensitive to the other jobs on this shared machine than wall time, which is
//            recorded beside it); run the binary under `taskset -c N` to pin it. --residency
//            distributed (default, the paper's distributed memory): each module from its own
//            encoding of only its voxels (engine/module_render.h ModuleRenderer), encoded before the
//            clock starts; replicated: from the whole volume's encoding (render_module_from, the
//            pool's default on one host), which walks every line of the module's slices up to its
//            window (volume blocks always use their own encoding).
//   traffic  the P ranks as loopback threads, each with its module rendered, composite with the
//            method's strategy (composite/ automatic: slice -> binary_swap, volume -> over_gather,
//            sheared / 1d -> merge_gatherv, 2d -> column_over_merge) through a TracingComm: every
//            message (bytes, peer) and the thread CPU time between messages, per rank, exactly;
//            --composite-repeats runs after a warm-up, compute times are the per-event medians.
//   model    per rank, the time model's terms (partition/time_cost.h: scanline visits, runs, samples estimated
//            by the view's opacity pass, partition/view_work.h) and its predicted time, to fit and check it;
//            the balanced methods cut on that estimate (PartitionOptions::work).
// --work-only skips the traffic (the balanced extension and the time-model fit need only the work).
// The 2-D grids of Tables 4-5 (every Pv x Ph = P for P in --grids) are run for the 2d method.
// JSON (--json): settings, then per sample, view and run the per-rank work, traffic and trace.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <numeric>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "bench_paths.h"
#include "bench_scaling_trace.h"
#include "comm/loopback_comm.h"
#include "mpi/parallel_scene.h"
#include "render/renderer.h"
#include "io/volume_io.h"
#include "partition/cut_frame.h"
#include "partition/time_cost.h"
#include "partition/view_work.h"

namespace fs = std::filesystem;
using nlohmann::json;
using sw::bench::TraceEvent;

namespace {

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

double wall_seconds() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

std::vector<std::string> split_list(const std::string& s, char sep = ',') {
  std::vector<std::string> out;
  size_t at = 0;
  while (at <= s.size()) {
    size_t cut = s.find(sep, at);
    if (cut == std::string::npos) cut = s.size();
    if (cut > at) out.push_back(s.substr(at, cut - at));
    at = cut + 1;
  }
  return out;
}

// "1-64" or "1,2,4,8" or "1-16,32,64".
std::vector<int> parse_ranks(const std::string& s) {
  std::vector<int> out;
  for (const std::string& part : split_list(s)) {
    const size_t dash = part.find('-');
    const int lo = std::stoi(part.substr(0, dash));
    const int hi = dash == std::string::npos ? lo : std::stoi(part.substr(dash + 1));
    if (lo < 1 || hi < lo || hi > 1024) throw std::invalid_argument("--ranks: bad range \"" + part + "\" (1..1024)");
    for (int p = lo; p <= hi; ++p) out.push_back(p);
  }
  return out;
}

// The presets of the paper's three kinds of sample (a sample's name starts with its kind).
std::string preset_for(const std::string& sample) {
  if (sample.rfind("brain", 0) == 0 || sample.rfind("mrbrain", 0) == 0) return "mr-brain";
  if (sample.rfind("head", 0) == 0 || sample.rfind("cthead", 0) == 0) return "ct-bone";
  if (sample.rfind("engine", 0) == 0) return "engine";
  return "linear-grey";
}

struct Settings {
  std::string data_dir;                 // sidecars of the samples
  std::vector<std::string> samples;     // sample names (sidecar base names)
  std::vector<std::string> methods = sw::partition_method_names();  // methods run (default: every one)
  std::vector<int> ranks;               // P values
  std::vector<int> sparse_ranks;        // P values for slice / volume / sheared (empty: every P)
  std::vector<int> grids{16, 32};       // P whose every 2-D grid is run
  std::vector<std::pair<double, double>> views{{30, 15}, {55, 25}, {125, -20}};  // azimuth, elevation
  int size = 256;                       // final image pixels per side (the paper's 256x256)
  int repeats = 5;                      // module-render rounds (median)
  int composite_repeats = 3;            // traced compositing runs (median per event)
  float ert = 0.95f;                    // early ray termination (Lacroute's renderer, as the paper's)
  bool replicated = false;              // modules from the whole encoding instead of their own
  bool work_only = false;               // no traced compositing
  std::string json_path;
};

// Per-view state every run of the view shares.
struct ViewState {
  sw::View view;
  sw::ViewFactorization f;
  sw::FrameTables tables;
  sw::AnyRle whole;  // the whole volume's encoding along the view's principal axis
  sw::ViewWork work;  // the view's runs and estimated composited samples per line (the balanced cuts' input)
};

sw::AnyRle encode_whole(const sw::test::Scene& s, int axis_k) {
  sw::EncodeInput in;
  in.classes = s.classes.data();
  in.normals = s.normals.empty() ? nullptr : s.normals.data();
  in.dims = s.volume->dims;
  in.alpha = &s.table.alpha;
  in.min_opacity = 0;
  in.axis_k = axis_k;
  if (s.shaded) return sw::encode_rle<sw::VoxelShaded>(in);
  return sw::encode_rle<sw::VoxelUnshaded>(in);
}

// Renders module `rank` into `out`: from the whole encoding, or (volume blocks) with its own renderer.
struct ModuleWork {
  const sw::test::Scene& scene;
  const ViewState& vs;
  const sw::Partition& part;
  sw::ModuleRenderOptions opt;
  std::vector<sw::ModuleRenderer> own;  // volume blocks only, one per rank

  ModuleWork(const sw::test::Scene& s, const ViewState& v, const sw::Partition& p, float ert, bool replicated)
      : scene(s), vs(v), part(p) {
    opt.ert_threshold = ert;
    opt.shading = s.shaded;
    if (!replicated || !sw::renders_from_whole_encoding(part)) own.resize(part.ranks());
  }
  void render(int rank, sw::IntermediateImage& out, sw::ModuleRenderStats* st) {
    if (own.empty())
      sw::render_module_from(vs.whole, vs.f, part, rank, scene.table, vs.tables, opt, out, st);
    else
      own[rank].render(vs.f, part, rank, scene.voxels(), scene.table, 1, vs.tables, opt, out, st);
  }
};

json trace_json(const std::vector<TraceEvent>& events) {
  json out = json::array();
  for (const TraceEvent& e : events) {
    switch (e.kind) {
      case TraceEvent::compute: out.push_back({"c", e.seconds}); break;
      case TraceEvent::send: out.push_back({"s", e.peer, e.bytes}); break;
      case TraceEvent::recv: out.push_back({"r", e.peer, e.bytes}); break;
      case TraceEvent::sendrecv: out.push_back({"x", e.peer, e.bytes, e.peer2, e.bytes2}); break;
      case TraceEvent::gatherv:
        if (e.from.empty()) out.push_back({"g", e.peer, e.bytes});
        else out.push_back({"g", e.peer, e.bytes, e.from});
        break;
    }
  }
  return out;
}

// Per-event median of the compute times over traces of identical structure (else the first trace).
std::vector<TraceEvent> median_trace(const std::vector<std::vector<TraceEvent>>& runs) {
  std::vector<TraceEvent> out = runs.front();
  for (const auto& r : runs)
    if (r.size() != out.size()) return out;
  for (size_t n = 0; n < out.size(); ++n) {
    if (out[n].kind != TraceEvent::compute) continue;
    std::vector<double> v;
    for (const auto& r : runs) v.push_back(r[n].seconds);
    out[n].seconds = median(v);
  }
  return out;
}

// One method's run at one P: its partition, its modules' renderer and its measured work.
struct MethodRun {
  std::string label;                          // the method, with "@u" / "@v" when its cut axis was fixed
  std::unique_ptr<const sw::Partition> part;  // on the heap: the renderer keeps a reference while runs move
  std::unique_ptr<ModuleWork> work;
  std::vector<std::vector<double>> cpu, wall;  // per rank, per round
  std::vector<sw::ModuleRenderStats> stats;    // per rank
  double partition_ms = 0;                     // make_partition's CPU time (the balanced cuts' cost)
};

// The voxel record the scene's renderer fetches (the time model's constants are per record).
sw::SampleKind sample_kind(const sw::test::Scene& scene) {
  return scene.table.grey && !scene.table.shaded ? sw::SampleKind::grey_unshaded : sw::SampleKind::colour_or_shaded;
}

MethodRun make_run(const Settings& set, const sw::test::Scene& scene, const ViewState& vs, const std::string& method,
                   int P, std::optional<sw::Grid> grid) {
  sw::PartitionOptions po;
  po.ranks = P;
  po.cost = &scene.cost;
  po.grid = grid;
  po.work = &vs.work;
  po.samples = sample_kind(scene);
  MethodRun m;
  m.label = method;
  std::string name = method;
  const size_t at = method.find('@');  // "1d@v": the method with its cut axis fixed
  if (at != std::string::npos) {
    name = method.substr(0, at);
    po.cut_axis = method.substr(at + 1) == "u" ? sw::CutAxis::u : sw::CutAxis::v;
  }
  const double c0 = sw::bench::thread_cpu_seconds();
  m.part = std::make_unique<const sw::Partition>(sw::make_partition(name, vs.f, po));
  m.partition_ms = 1e3 * (sw::bench::thread_cpu_seconds() - c0);
  m.work = std::make_unique<ModuleWork>(scene, vs, *m.part, set.ert, set.replicated);
  m.cpu.resize(P);
  m.wall.resize(P);
  m.stats.resize(P);
  return m;
}

// Work: every module of every run alone, the rounds interleaved across the runs' modules (several
// methods at one P are measured under the same load, module after module, round after round).
void measure_work(const Settings& set, std::vector<MethodRun>& runs) {
  sw::IntermediateImage img;
  for (MethodRun& m : runs)
    for (int r = 0; r < m.part->ranks(); ++r) m.work->render(r, img, &m.stats[r]);  // warm-up (volume blocks: encodes)
  for (int rep = 0; rep < set.repeats; ++rep)
    for (MethodRun& m : runs)
      for (int r = 0; r < m.part->ranks(); ++r) {
        const double w0 = wall_seconds(), c0 = sw::bench::thread_cpu_seconds();
        m.work->render(r, img, &m.stats[r]);
        m.cpu[r].push_back(sw::bench::thread_cpu_seconds() - c0);
        m.wall[r].push_back(wall_seconds() - w0);
      }
}

json run_json(const Settings& set, const sw::test::Scene& scene, const ViewState& vs, MethodRun& run) {
  const sw::Partition& part = *run.part;
  const int P = part.ranks();
  ModuleWork& work = *run.work;
  const std::vector<std::vector<double>>& cpu = run.cpu;
  const std::vector<std::vector<double>>& wall = run.wall;
  const std::vector<sw::ModuleRenderStats>& stats = run.stats;
  const sw::CutFrame cut_frame = sw::make_cut_frame(vs.f, part.cut_axis);
  const sw::ColumnCost nt = sw::column_cost_for(vs.f, part.cut_axis, &scene.cost);
  const sw::StripTime model(cut_frame, nt, &vs.work, sw::calibrated_time_model(sample_kind(scene)));

  // Traffic: the P ranks on loopback threads, traced.
  const sw::CompositeStrategy strategy = sw::CompositeStrategy::create("automatic");
  std::vector<std::vector<TraceEvent>> traces(P);
  std::vector<uint64_t> counted(P);  // the Communicator's own payload count, to check the trace against
  const sw::Vec3 background{0, 0, 0};
  if (!set.work_only) sw::run_loopback(P, [&](sw::Communicator& comm) {
    const int me = comm.rank();
    sw::test::RankState st;
    work.render(me, st.partial, nullptr);
    sw::bench::TracingComm tc(comm);
    sw::test::Frame fr;  // the compositor reads the view, factorization and partition from here
    fr.view = vs.view;
    fr.f = vs.f;
    fr.partition = part;
    st.ctx.want_rgba8 = true;  // the service's 8-bit finish (png, jpeg, webp, raw replies)
    st.ctx.background = &background;
    std::vector<std::vector<TraceEvent>> runs;
    for (int rep = 0; rep <= set.composite_repeats; ++rep) {
      tc.start();
      sw::test::composite_with(tc, fr, strategy, st);
      std::vector<TraceEvent> t = tc.finish();
      if (rep > 0) runs.push_back(std::move(t));  // rep 0 sizes the buffers
    }
    traces[me] = median_trace(runs);
    counted[me] = st.ctx.bytes_sent;
  });

  json ranks = json::array(), traffic = json::array(), trace = json::array();
  for (int r = 0; r < P; ++r) {
    const sw::Module& m = part.modules[r];
    // Volume blocks own samples, not lines: the model is for the strip methods.
    const bool front = part.compositing == sw::Compositing::merge || m.front_to_back_order == 0;
    const sw::TimeTerms terms = model.terms(m.strip, m.slices, front);
    ranks.push_back({{"cpu_ms", 1e3 * median(cpu[r])},
                     {"wall_ms", 1e3 * median(wall[r])},
                     {"voxels_composited", stats[r].voxels_composited},
                     {"voxel_count", m.voxel_count},
                     {"nontransparent", m.nontransparent_count},
                     {"region", {m.region_u.size(), m.region_v.size()}},
                     {"empty", m.empty},
                     {"model", {{"lines", terms.lines},
                                {"slices", terms.slices},
                                {"runs", terms.runs},
                                {"samples", terms.samples},
                                {"front", front},
                                {"predicted_ms", 1e-6 * sw::predicted_ns(model.model(), terms)}}}});
    if (set.work_only) continue;
    const sw::bench::TraceTraffic t = sw::bench::traffic_of(traces[r]);
    traffic.push_back({{"bytes_sent", t.bytes_sent},
                       {"bytes_received", t.bytes_received},
                       {"messages_sent", t.messages_sent},
                       {"messages_received", t.messages_received},
                       {"compute_ms", 1e3 * t.compute_seconds},
                       {"communicator_bytes_sent", counted[r]}});
    trace.push_back(trace_json(traces[r]));
  }
  json out = {{"method", run.label},
          {"P", P},
          {"grid", {part.grid.rows, part.grid.cols}},
          {"case", sw::partition_case_name(part.pcase)},
          {"tan_theta", part.tan_theta},
          {"cut_axis", sw::cut_axis_name(part.cut_axis)},
          {"compositing", sw::compositing_name(part.compositing)},
          {"partition_ms", run.partition_ms},
          {"ranks", ranks}};
  if (!set.work_only) {
    out["traffic"] = traffic;
    out["trace"] = trace;
  }
  return out;
}

json run_sample(const Settings& set, const std::string& name) {
  const std::string path = (fs::path(set.data_dir) / (name + ".json")).string();
  auto vol = std::make_shared<const sw::Volume>(sw::load_volume(path));
  const std::string preset = preset_for(name);
  const sw::test::Scene scene(vol, sw::preset(preset));
  const double nt = double(scene.cost.total) / (double(vol->dims[0]) * vol->dims[1] * vol->dims[2]);
  std::printf("== %s %dx%dx%d, preset %s, %.1f%% non-transparent\n", name.c_str(), vol->dims[0], vol->dims[1],
              vol->dims[2], preset.c_str(), 100 * nt);
  std::fflush(stdout);

  // The serial renderer's work, to check the modules against (same options).
  sw::Renderer serial(vol);
  serial.set_transfer_function(scene.tf);
  sw::RenderOptions ro;
  ro.ert_threshold = set.ert;

  json views = json::array();
  std::map<int, sw::AnyRle> encodings;  // per principal axis
  for (const auto& [az, el] : set.views) {
    ViewState vs;
    vs.view.azimuth = az;
    vs.view.elevation = el;
    vs.view.width = vs.view.height = set.size;
    vs.f = sw::factorize(sw::image_from_voxel(vs.view, vol->dims, vol->spacing), vol->dims, vol->spacing);
    sw::build_frame_tables(scene.table, vs.f.sample_length, vs.view.world_from_volume_rotation(), &vs.tables);
    const double w0 = wall_seconds();
    vs.work = sw::estimate_view_work(scene.classes.data(), vol->dims, scene.table.alpha, vs.f, set.ert, 0.0f);
    const double work_ms = 1e3 * (wall_seconds() - w0);
    if (set.replicated) {
      if (!encodings.count(vs.f.axis_k)) encodings[vs.f.axis_k] = encode_whole(scene, vs.f.axis_k);
      vs.whole = encodings[vs.f.axis_k];
    }
    sw::RenderStats rs;
    serial.render(vs.view, ro, &rs);
    std::vector<double> serial_ms;
    for (int rep = 0; rep < set.repeats; ++rep) {
      const double c0 = sw::bench::thread_cpu_seconds();
      serial.render(vs.view, ro, &rs);
      serial_ms.push_back(1e3 * (sw::bench::thread_cpu_seconds() - c0));
    }

    json runs = json::array();
    // Runs measured together (interleaved): one, or with --work-only every method at the same P.
    auto run = [&](const std::vector<std::string>& methods, int P, std::optional<sw::Grid> grid) {
      const double t0 = wall_seconds();
      std::vector<MethodRun> group;
      for (const std::string& m : methods) group.push_back(make_run(set, scene, vs, m, P, grid));
      measure_work(set, group);
      for (MethodRun& g : group) {
        json r = run_json(set, scene, vs, g);
        double worst = 0;
        for (const json& k : r["ranks"]) worst = std::max(worst, k["cpu_ms"].get<double>());
        std::printf("  az %g el %g %-12s P %2d grid %2dx%-2d axis %s slowest rank %7.3f ms (%.2f s)\n", az, el,
                    g.label.c_str(), P, g.part->grid.rows, g.part->grid.cols, sw::cut_axis_name(g.part->cut_axis),
                    worst, wall_seconds() - t0);
        std::fflush(stdout);
        runs.push_back(std::move(r));
      }
    };
    auto paper_only = [](const std::string& m) { return m == "slice" || m == "volume" || m == "sheared"; };
    if (set.work_only) {
      for (int P : set.ranks) {
        std::vector<std::string> at_p;
        for (const std::string& m : set.methods)
          if (!paper_only(m) || set.sparse_ranks.empty() ||
              std::count(set.sparse_ranks.begin(), set.sparse_ranks.end(), P))
            at_p.push_back(m);
        run(at_p, P, {});
      }
    } else {
      for (const std::string& method : set.methods)
        for (int P : (paper_only(method) && !set.sparse_ranks.empty()) ? set.sparse_ranks : set.ranks)
          run({method}, P, {});
    }
    for (int P : set.grids)
      for (int pv = 1; pv <= P; ++pv)
        if (P % pv == 0) run({"2d"}, P, sw::Grid{pv, P / pv});
    views.push_back({{"azimuth", az},
                     {"elevation", el},
                     {"axis_k", vs.f.axis_k},
                     {"shear", {vs.f.shear_i, vs.f.shear_j}},
                     {"inter", {vs.f.inter_width, vs.f.inter_height}},
                     {"serial", {{"cpu_ms", median(serial_ms)}, {"voxels_composited", rs.voxels_composited}}},
                     {"view_work", {{"wall_ms", work_ms}, {"samples_estimated", std::accumulate(vs.work.composited_j.begin(), vs.work.composited_j.end(), int64_t(0))}}},
                     {"runs", runs}});
  }
  return {{"name", name},
          {"dims", vol->dims},
          {"preset", preset},
          {"nontransparent_fraction", nt},
          {"n", *std::max_element(vol->dims.begin(), vol->dims.end())},
          {"views", views}};
}

}  // namespace

int main(int argc, char** argv) {
  Settings s;
  s.data_dir = (sw::bench::repo_root() / "var" / "paper_data").string();
  s.samples = {"brain_small", "brain_large", "head_small", "head_medium", "head_large", "engine"};
  s.json_path = (sw::bench::repo_root() / "var" / "scaling" / "bench_scaling.json").string();
  std::string samples, methods, ranks = "1-64", sparse, grids = "16,32", views;
  CLI::App app{"Per-rank work and exact compositing traffic per partition method, P and view"};
  app.add_option("--data-dir", s.data_dir, "folder of the samples' JSON sidecars");
  app.add_option("--samples", samples, "comma-separated sample names (default: the paper's six)");
  app.add_option("--methods", methods, "comma-separated partition methods (default: all seven); name@u or name@v fixes the cut axis");
  app.add_option("--ranks", ranks, "P values, e.g. 1-64 or 1,2,4,8");
  app.add_option("--sparse-ranks", sparse, "P values for slice, volume and sheared (default: --ranks)");
  app.add_option("--grids", grids, "P whose every 2-D grid Pv x Ph is run for 2d (empty: none)");
  app.add_option("--views", views, "azimuth:elevation pairs, comma-separated (default 30:15,55:25,125:-20)");
  app.add_option("--size", s.size, "final image side, pixels")->check(CLI::Range(16, 2048));
  app.add_option("--repeats", s.repeats, "module-render rounds (median)")->check(CLI::Range(1, 1000));
  app.add_option("--composite-repeats", s.composite_repeats, "traced compositing runs")->check(CLI::Range(1, 100));
  app.add_option("--ert", s.ert, "early ray termination threshold (1 = exact)")->check(CLI::Range(0.01, 1.0));
  std::string residency = "distributed";
  app.add_option("--residency", residency, "distributed: each module its own encoding; replicated: the whole one")
      ->check(CLI::IsMember({"distributed", "replicated"}));
  app.add_option("--json", s.json_path, "output JSON");
  app.add_flag("--work-only", s.work_only, "module work only, no traced compositing");
  CLI11_PARSE(app, argc, argv);
  s.replicated = residency == "replicated";
  try {
    if (!samples.empty()) s.samples = split_list(samples);
    if (!methods.empty()) s.methods = split_list(methods);
    for (const std::string& m : s.methods) {  // names checked before any work
      const size_t at = m.find('@');
      if (at != std::string::npos && m.substr(at + 1) != "u" && m.substr(at + 1) != "v")
        throw std::invalid_argument("--methods: \"" + m + "\": the cut axis after @ is u or v");
      sw::PartitionMethod::create(m.substr(0, at));
    }
    s.ranks = parse_ranks(ranks);
    if (!sparse.empty()) s.sparse_ranks = parse_ranks(sparse);
    s.grids.clear();
    for (const std::string& g : split_list(grids)) s.grids.push_back(std::stoi(g));
    if (!views.empty()) {
      s.views.clear();
      for (const std::string& v : split_list(views)) {
        const auto ae = split_list(v, ':');
        if (ae.size() != 2) throw std::invalid_argument("--views: \"" + v + "\" is not azimuth:elevation");
        s.views.emplace_back(std::stod(ae[0]), std::stod(ae[1]));
      }
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_scaling: %s\n", e.what());
    return 2;
  }

  json samples_out = json::array();
  for (const std::string& name : s.samples) samples_out.push_back(run_sample(s, name));
  json views_out = json::array();
  for (const auto& [az, el] : s.views) views_out.push_back({az, el});
  json out = {{"settings",
               {{"data_dir", s.data_dir},
                {"size", s.size},
                {"repeats", s.repeats},
                {"composite_repeats", s.composite_repeats},
                {"ert", s.ert},
                {"residency", residency},
                {"work_only", s.work_only},
                {"views", views_out},
                {"time", "thread CPU time (cpu_ms, compute events); wall_ms beside it"},
                {"strategy", "automatic"}}},
              {"samples", samples_out}};
  fs::create_directories(fs::path(s.json_path).parent_path());
  std::ofstream(s.json_path) << out.dump() << "\n";
  std::printf("wrote %s\n", s.json_path.c_str());
  return 0;
}
