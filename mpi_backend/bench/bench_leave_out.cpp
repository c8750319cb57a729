// bench_leave_out.cpp: what each skip saves (issue 13, "leave out what a scene does not need").
//
// Every skip is measured by really running with it and without it, A/B interleaved within the run
// (the order alternates each round), medians over the rounds:
//   serial renderer (one thread; render/leave_out.h switches, off in production):
//     transparent runs, opaque pixels (ERT 1: exact; 0.95: bounded), class-only records for an
//     unshaded TF, 2 channels for a grey table, the cached classification when only the view changes;
//   engine on loopback ranks (threads, one core under taskset; EngineSettings::leave_out):
//     repartitioning when the case did not change (distributed residency, small orbit steps),
//     compositing stages a layout does not need (merge_gatherv against column_over_merge on a merge
//     partition, over_gather against binary_swap on an over partition), bytes outside a partial
//     image's bounding box (sent against the whole windows, whose size the partition gives) and
//     empty ranks (ranks whose module composites nothing: what they send and spend).
// Prints a table per part and writes results/leave_out.json (scripts/leave_out_report.py makes the .md).
#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <fstream>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "bench_paths.h"
#include "comm/loopback_comm.h"
#include "engine/engine.h"
#include "io/volume_io.h"
#include "partition/partition.h"
#include "render/renderer.h"
#include "transfer/transfer_function.h"
#include "view/factorization.h"

namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }
double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

struct Subject {
  std::string dataset;  // catalog name (<data>/<dataset>.json)
  std::string preset;   // its transfer function
};

// One view per principal axis and an oblique one; the principal axis measured is reported.
struct NamedView {
  std::string name;
  double azimuth, elevation;
};
const NamedView kViews[] = {{"z", 15, 10}, {"x", 80, 15}, {"y", 20, 75}, {"oblique", 40, 35}};

sw::View make_view(const NamedView& nv, int size, double d_azimuth = 0) {
  sw::View v;
  v.azimuth = nv.azimuth + d_azimuth;
  v.elevation = nv.elevation;
  v.width = v.height = size;
  return v;
}

// Largest 8-bit channel difference between two images (0: the same bytes after conversion).
int max_diff_8bit(const sw::Image& a, const sw::Image& b) {
  const std::vector<uint8_t> x = sw::to_rgba8(a), y = sw::to_rgba8(b);
  int m = 0;
  for (size_t n = 0; n < x.size(); ++n) m = std::max(m, std::abs(int(x[n]) - int(y[n])));
  return m;
}
// Largest difference of a premultiplied float channel.
double max_diff_float(const sw::Image& a, const sw::Image& b) {
  double m = a.rgba.size() == b.rgba.size() ? 0 : 1;
  for (size_t n = 0; n < std::min(a.rgba.size(), b.rgba.size()); ++n)
    m = std::max(m, double(std::fabs(a.rgba[n] - b.rgba[n])));
  return m;
}
bool bitwise_equal(const sw::Image& a, const sw::Image& b) {
  return a.rgba.size() == b.rgba.size() && std::memcmp(a.rgba.data(), b.rgba.data(), a.rgba.size() * 4) == 0;
}

// The preset's colours replaced by their luminance (a grey scene), or its shading off.
sw::TransferFunction grey_variant(sw::TransferFunction tf) {
  if (tf.color.empty()) return tf;
  for (auto& c : tf.color) {
    const double l = 0.2126 * c.rgb[0] + 0.7152 * c.rgb[1] + 0.0722 * c.rgb[2];
    c.rgb = {l, l, l};
  }
  return tf;
}
sw::TransferFunction unshaded_variant(sw::TransferFunction tf) {
  tf.shading.enabled = false;
  return tf;
}

// A serial skip: the TF it runs on, the options with the skip (A) and without it (B).
struct SerialSkip {
  std::string skip;        // what is left out
  std::string tf_note;     // how the TF differs from the preset ("" = the preset)
  std::function<sw::TransferFunction(const sw::TransferFunction&)> tf;
  sw::RenderOptions with, without;
  bool exact = true;       // the images must be bitwise equal (else: the bound is reported)
  bool orbit = false;      // the view moves by 1 degree each round (classification: only the view changes)
  int rounds = 0;          // 0: the run's default
};

std::vector<SerialSkip> serial_skips(const sw::TransferFunction& preset) {
  std::vector<SerialSkip> s;
  auto same = [](const sw::TransferFunction& t) { return t; };
  {
    SerialSkip k{"transparent voxel runs", "", same, {}, {}};
    k.without.leave_out.transparent_runs = false;
    s.push_back(k);
  }
  {
    SerialSkip k{"opaque pixels (ERT 1)", "", same, {}, {}};
    k.without.leave_out.opaque_pixels = false;
    s.push_back(k);
  }
  {
    SerialSkip k{"opaque pixels (ERT 0.95, bounded)", "", same, {}, {}};
    k.with.ert_threshold = 0.95f;
    k.without.leave_out.opaque_pixels = false;
    k.exact = false;
    s.push_back(k);
  }
  {
    SerialSkip k{"shading (unshaded TF)", preset.shading.enabled ? "shading off" : "", unshaded_variant, {}, {}};
    k.without.leave_out.unshaded_records = false;
    s.push_back(k);
  }
  {
    SerialSkip k{"colour channels (grey TF: 2 vs 4)", preset.is_grey() ? "" : "colours as luminance", grey_variant,
                 {}, {}};
    k.without.leave_out.grey_channels = false;
    s.push_back(k);
  }
  {
    SerialSkip k{"classification (view change only)", "", same, {}, {}};
    k.without.leave_out.cached_classification = false;
    k.orbit = true;
    k.rounds = 3;
    s.push_back(k);
  }
  return s;
}

// This thread's CPU time (ms): on a loaded machine the wall time also counts the time the
// scheduler gave to other processes; the CPU time is the frame's own work.
double thread_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

struct Frame {
  double cpu_ms = 0;   // the render's thread CPU time
  double wall_ms = 0;  // and its wall time
  sw::RenderStats st;
  sw::Image image;
};
Frame timed_render(sw::Renderer& r, const sw::View& v, const sw::RenderOptions& o) {
  Frame f;
  auto t0 = Clock::now();
  const double c0 = thread_cpu_ms();
  f.image = r.render(v, o, &f.st);
  f.cpu_ms = thread_cpu_ms() - c0;
  f.wall_ms = ms_since(t0);
  return f;
}

json serial_part(const std::string& data, const std::vector<Subject>& subjects, int size, int rounds) {
  json rows = json::array();
  std::printf("%-8s %-7s %-4s %-36s %9s %9s %7s %6s  %s\n", "data", "view", "axis", "skip", "CPU with", "without",
              "ratio", "diff", "work with / without");
  for (const Subject& sub : subjects) {
    auto vol = std::make_shared<const sw::Volume>(sw::load_volume(data + "/" + sub.dataset + ".json"));
    const sw::TransferFunction preset = sw::preset(sub.preset);
    for (const SerialSkip& k : serial_skips(preset)) {
      const sw::TransferFunction tf = k.tf(preset);
      sw::Renderer a(vol), b(vol);  // each keeps its own caches (encodings, classification)
      a.set_transfer_function(tf);
      b.set_transfer_function(tf);
      const int n_rounds = k.rounds ? k.rounds : rounds;
      for (const NamedView& nv : kViews) {
        timed_render(a, make_view(nv, size, -1), k.with);  // warm: this axis's encoding
        timed_render(b, make_view(nv, size, -1), k.without);
        std::vector<double> ta, tb, wa, wb, ca, cb, ea, eb;
        Frame fa, fb;
        bool equal = true;
        int diff = 0;
        double diff_float = 0;
        for (int r = 0; r < n_rounds; ++r) {
          const sw::View v = make_view(nv, size, k.orbit ? 0.5 * r : 0);
          if (r % 2 == 0) fa = timed_render(a, v, k.with), fb = timed_render(b, v, k.without);
          else fb = timed_render(b, v, k.without), fa = timed_render(a, v, k.with);
          ta.push_back(fa.cpu_ms), tb.push_back(fb.cpu_ms);
          wa.push_back(fa.wall_ms), wb.push_back(fb.wall_ms);
          ca.push_back(fa.st.classify_ms), cb.push_back(fb.st.classify_ms);
          ea.push_back(fa.st.encode_ms), eb.push_back(fb.st.encode_ms);
          equal = equal && bitwise_equal(fa.image, fb.image);
          diff = std::max(diff, max_diff_8bit(fa.image, fb.image));
          diff_float = std::max(diff_float, max_diff_float(fa.image, fb.image));
        }
        const double ma = median(ta), mb = median(tb);
        json row = {{"part", "serial"}, {"dataset", sub.dataset}, {"tf", sub.preset}, {"tf_note", k.tf_note},
                    {"view", nv.name}, {"azimuth", nv.azimuth}, {"elevation", nv.elevation},
                    {"principal_axis", std::string(1, "xyz"[fa.st.principal_axis])}, {"skip", k.skip},
                    {"metric", "frame CPU ms"}, {"with", ma}, {"without", mb}, {"saved", mb - ma},
                    {"ratio", ma > 0 ? mb / ma : 0}, {"rounds", n_rounds}, {"exact", k.exact},
                    {"bitwise_equal", equal}, {"max_diff_8bit", diff},
                    {"max_diff_float", diff_float}, {"with_all_ms", ta}, {"without_all_ms", tb},
                    {"wall_ms", {median(wa), median(wb)}},
                    {"classify_ms", {median(ca), median(cb)}}, {"encode_ms", {median(ea), median(eb)}},
                    {"rle_voxels", {fa.st.rle_voxels, fb.st.rle_voxels}}, {"rle_bytes", {fa.st.rle_bytes, fb.st.rle_bytes}},
                    {"voxels_composited", {fa.st.voxels_composited, fb.st.voxels_composited}},
                    {"pixels_skipped_opaque", {fa.st.pixels_skipped_opaque, fb.st.pixels_skipped_opaque}},
                    {"channels", {fa.st.channels, fb.st.channels}}};
        char work[96];
        if (k.skip.rfind("transparent", 0) == 0)
          std::snprintf(work, sizeof work, "records %.2fM / %.2fM", fa.st.rle_voxels / 1e6, fb.st.rle_voxels / 1e6);
        else if (k.skip.rfind("opaque", 0) == 0)
          std::snprintf(work, sizeof work, "samples %.2fM / %.2fM", fa.st.voxels_composited / 1e6,
                        fb.st.voxels_composited / 1e6);
        else if (k.skip.rfind("shading", 0) == 0)
          std::snprintf(work, sizeof work, "encoding %.1f / %.1f MB", fa.st.rle_bytes / 1e6, fb.st.rle_bytes / 1e6);
        else if (k.skip.rfind("colour", 0) == 0)
          std::snprintf(work, sizeof work, "channels %d / %d", fa.st.channels, fb.st.channels);
        else
          std::snprintf(work, sizeof work, "classify %.1f / %.1f ms, encode %.1f / %.1f", median(ca), median(cb),
                        median(ea), median(eb));
        std::printf("%-8s %-7s %-4s %-36s %9.2f %9.2f %7.2f %6s  %s\n", sub.dataset.c_str(), nv.name.c_str(),
                    row["principal_axis"].get<std::string>().c_str(), k.skip.c_str(), ma, mb, mb / ma,
                    equal ? "bits" : std::to_string(diff).c_str(), work);
        std::fflush(stdout);
        rows.push_back(row);
      }
    }
  }
  return rows;
}

// ---- The engine on loopback ranks -------------------------------------------------------------

json render_request(const Subject& s, const NamedView& nv, double d_azimuth, int size, const std::string& method,
                    const std::string& compositing) {
  return {{"v", 1}, {"type", "render"}, {"dataset", s.dataset}, {"width", size}, {"height", size},
          {"transfer_function", s.preset}, {"format", "raw"}, {"method", method}, {"compositing", compositing},
          {"view", {{"azimuth", nv.azimuth + d_azimuth}, {"elevation", nv.elevation}}}};
}

struct EngineFrame {
  json header;
  std::vector<unsigned char> payload;
};

int max_diff_bytes(const std::vector<unsigned char>& a, const std::vector<unsigned char>& b) {
  if (a.size() != b.size()) return 256;
  int m = 0;
  for (size_t n = 0; n < a.size(); ++n) m = std::max(m, std::abs(int(a[n]) - int(b[n])));
  return m;
}
int64_t sum_ranks(const json& h, const char* field) {
  int64_t s = 0;
  for (const json& r : h["ranks"]) s += r.value(field, int64_t(0));
  return s;
}

// Runs `body` on P loopback ranks, each with one engine per settings; returns rank 0's frames.
// body(engines, handle) where handle(e, request) runs the request on engine e on every rank.
using Handle = std::function<EngineFrame(int engine, const json& request)>;
void with_engines(int P, const std::vector<sw::EngineSettings>& settings, const std::function<void(const Handle&)>& body) {
  std::vector<EngineFrame> out(1);
  sw::run_loopback(P, [&](sw::Communicator& comm) {
    std::vector<std::unique_ptr<sw::Engine>> engines;
    for (const sw::EngineSettings& s : settings) engines.push_back(std::make_unique<sw::Engine>(comm, s));
    // Every rank runs the same sequence of requests (collective); rank 0 keeps the replies.
    Handle handle = [&](int e, const json& req) {
      sw::Reply r = engines[e]->handle(sw::parse_request(req, P));
      if (comm.rank() == 0 && !r.header.value("ok", false))
        throw std::runtime_error("request failed: " + r.header.dump());
      return EngineFrame{r.header, r.payload};
    };
    body(handle);  // the same calls on every rank; only rank 0's results are kept by the body
  });
}

json engine_part(const std::string& data, const std::vector<Subject>& subjects, int size, int rounds) {
  json rows = json::array();
  const std::string cache = "/tmp/sw-leave-out-cache";
  auto settings = [&](sw::Residency res, bool skip_unchanged) {
    sw::EngineSettings s;
    s.catalog.dirs = {data};
    s.cache_dir = cache;
    s.residency = res;
    s.leave_out.unchanged_modules = skip_unchanged;
    return s;
  };
  std::printf("\n%-8s %-7s %-4s %-42s %11s %11s %7s %6s\n", "data", "view", "axis", "skip (engine, loopback ranks)",
              "with", "without", "ratio", "diff");
  auto print = [](const json& row) {
    std::printf("%-8s %-7s %-4s %-42s %11.2f %11.2f %7.2f %6s  %s\n", row["dataset"].get<std::string>().c_str(),
                row["view"].get<std::string>().c_str(), row["principal_axis"].get<std::string>().c_str(),
                (row["skip"].get<std::string>() + " [" + row["metric"].get<std::string>() + "]").c_str(),
                row["with"].get<double>(), row["without"].get<double>(), row["ratio"].is_null() ? 0.0 : row["ratio"].get<double>(),
                row["bitwise_equal"].get<bool>() ? "bits" : std::to_string(row["max_diff_8bit"].get<int>()).c_str(),
                row.value("note", std::string()).c_str());
    std::fflush(stdout);
  };
  auto make_row = [](const Subject& s, const NamedView& nv, const json& h, const std::string& skip, int P,
                     const std::string& metric, double with, double without, bool equal, int diff) {
    return json{{"part", "engine"}, {"dataset", s.dataset}, {"tf", s.preset}, {"tf_note", ""}, {"view", nv.name},
                {"azimuth", nv.azimuth}, {"elevation", nv.elevation},
                {"principal_axis", h["partition"]["principal_axis"]}, {"skip", skip}, {"ranks", P},
                {"method", h["partition"]["method"]}, {"metric", metric}, {"with", with}, {"without", without},
                {"saved", without - with}, {"ratio", with > 0 ? json(without / with) : json(nullptr)}, {"exact", true},
                {"bitwise_equal", equal}, {"max_diff_8bit", diff}};
  };

  for (const Subject& sub : subjects) {
    const sw::VolumeFileInfo header = sw::read_volume_info(data + "/" + sub.dataset + ".json");
    const int channels = sw::preset(sub.preset).is_grey() ? 2 : 4;

    // 1. Repartitioning when the case did not change: distributed residency, 1d strips, the view
    //    moving by 0.25 degree a frame; A skips the exchange when the stored modules cover the new
    //    ones, B rebuilds every store every frame. Bytes and ms from the reply.
    // 2. Compositing stages: merge_gatherv against column_over_merge (a merge partition needs no
    //    `over`), over_gather against binary_swap (an over partition needs no swap rounds).
    const int P = 4;
    with_engines(P, {settings(sw::Residency::distributed, true), settings(sw::Residency::distributed, false),
                     settings(sw::Residency::replicated, true)},
                 [&](const Handle& handle) {
      for (const NamedView& nv : kViews) {
        handle(0, render_request(sub, nv, -0.25, size, "1d", "automatic"));  // warm: load, classify, place
        handle(1, render_request(sub, nv, -0.25, size, "1d", "automatic"));
        std::vector<double> ms_a, ms_b, mb_a, mb_b;
        int rep_a = 0, rep_b = 0, diff = 0;
        bool equal = true;
        json h;
        for (int r = 0; r < rounds; ++r) {
          const json req = render_request(sub, nv, 0.25 * r, size, "1d", "automatic");
          EngineFrame fa, fb;
          if (r % 2 == 0) fa = handle(0, req), fb = handle(1, req);
          else fb = handle(1, req), fa = handle(0, req);
          if (fa.header.is_null()) continue;  // ranks other than 0
          h = fa.header;
          ms_a.push_back(fa.header["timings_ms"]["repartition"]), ms_b.push_back(fb.header["timings_ms"]["repartition"]);
          mb_a.push_back(fa.header.value("bytes_moved", 0.0) / 1e6), mb_b.push_back(fb.header.value("bytes_moved", 0.0) / 1e6);
          rep_a += fa.header.value("repartitioned", false) ? 1 : 0;
          rep_b += fb.header.value("repartitioned", false) ? 1 : 0;
          equal = equal && fa.payload == fb.payload;
          diff = std::max(diff, max_diff_bytes(fa.payload, fb.payload));
        }
        if (h.is_null()) continue;
        const std::string skip = "repartition (case unchanged)";
        char note[128];
        std::snprintf(note, sizeof note, "repartitioned %d / %d of %d frames", rep_a, rep_b, rounds);
        // Stage times and bytes only: on loopback ranks rank 0's frame time leaves out the work
        // the other ranks did before rank 0 started the frame (it was encoding the previous one).
        for (auto [metric, a, b] : {std::tuple{"repartition ms", median(ms_a), median(ms_b)},
                                    std::tuple{"MB moved", median(mb_a), median(mb_b)}}) {
          json row = make_row(sub, nv, h, skip, P, metric, a, b, equal, diff);
          row["note"] = note;
          row["repartitioned_frames"] = {rep_a, rep_b};
          print(row);
          rows.push_back(row);
        }
      }
      // Compositing stages on the replicated engine (no repartition to blur the times).
      struct Stage {
        std::string method, skip, with, without;
      };
      const Stage stages[] = {{"1d-balanced", "over stage (merge partition)", "merge_gatherv", "column_over_merge"},
                              {"volume", "binary-swap rounds (over partition)", "over_gather", "binary_swap"}};
      for (const Stage& st : stages)
        for (const NamedView& nv : kViews) {
          handle(2, render_request(sub, nv, 0, size, st.method, st.with));  // warm
          handle(2, render_request(sub, nv, 0, size, st.method, st.without));
          std::vector<double> ca, cb, ba, bb;
          bool equal = true;
          int diff = 0;
          json h;
          for (int r = 0; r < rounds; ++r) {
            EngineFrame fa, fb;
            const json qa = render_request(sub, nv, 0, size, st.method, st.with);
            const json qb = render_request(sub, nv, 0, size, st.method, st.without);
            if (r % 2 == 0) fa = handle(2, qa), fb = handle(2, qb);
            else fb = handle(2, qb), fa = handle(2, qa);
            if (fa.header.is_null()) continue;
            h = fa.header;
            ca.push_back(fa.header["timings_ms"]["composite"]), cb.push_back(fb.header["timings_ms"]["composite"]);
            ba.push_back(sum_ranks(fa.header, "bytes_sent") / 1e3), bb.push_back(sum_ranks(fb.header, "bytes_sent") / 1e3);
            equal = equal && fa.payload == fb.payload;
            diff = std::max(diff, max_diff_bytes(fa.payload, fb.payload));
          }
          if (h.is_null()) continue;
          for (auto [metric, a, b] : {std::tuple{"composite ms", median(ca), median(cb)},
                                      std::tuple{"kB sent", median(ba), median(bb)}}) {
            json row = make_row(sub, nv, h, st.skip, P, metric, a, b, equal, diff);
            row["exact"] = false;  // `over` regrouped: reported, not required to be bitwise
            row["note"] = st.with + " vs " + st.without;
            print(row);
            rows.push_back(row);
          }
        }
    });

    // 3. Bytes outside a partial image's bounding box, and empty ranks: volume blocks at P = 8
    //    (over_gather: every rank but 0 sends its partial image, cropped to its non-zero pixels).
    //    Without the crop a rank would send its whole window: region_u x region_v x channels floats
    //    and a 24-byte piece header; the partition gives the windows.
    const int P8 = 8;
    with_engines(P8, {settings(sw::Residency::replicated, true)}, [&](const Handle& handle) {
      for (const NamedView& nv : kViews) {
        const json req = render_request(sub, nv, 0, size, "volume", "over_gather");
        handle(0, req);  // warm
        std::vector<double> sent, ms_empty, ms_busy;
        std::vector<int> empty;  // ranks whose module composited nothing (last frame)
        json h;
        for (int r = 0; r < rounds; ++r) {
          EngineFrame f = handle(0, req);
          if (f.header.is_null()) continue;
          h = f.header;
          int64_t s = 0;
          empty.clear();
          for (const json& rk : h["ranks"]) {
            if (rk["rank"].get<int>() != 0) s += rk["bytes_sent"].get<int64_t>();
            const bool none = rk["voxels_composited"].get<int64_t>() == 0;
            if (none) empty.push_back(rk["rank"].get<int>());
            (none ? ms_empty : ms_busy).push_back(rk["render_ms"].get<double>());
          }
          sent.push_back(double(s));
        }
        if (h.is_null()) continue;
        const sw::View view = make_view(nv, size);
        const sw::ViewFactorization f = sw::factorize(sw::image_from_voxel(view, header.dims, header.spacing),
                                                      header.dims, header.spacing);
        sw::PartitionOptions popt;
        popt.ranks = P8;
        const sw::Partition part = sw::make_partition("volume", f, popt);
        // A whole window on the wire: a 24-byte piece header and its floats (composite/pieces.h).
        auto window_bytes = [&](const sw::Module& m) {
          const int64_t area = int64_t(m.region_u.size()) * m.region_v.size();
          return area > 0 ? 24 + area * channels * 4 : 0;
        };
        int64_t full = 0, empty_full = 0, empty_sent = 0;
        for (const sw::Module& m : part.modules)
          if (m.rank != 0) full += window_bytes(m);
        for (int q : empty) {
          if (q != 0) empty_full += window_bytes(part.modules[q]);
          empty_sent += h["ranks"][q]["bytes_sent"].get<int64_t>();
        }
        json row = make_row(sub, nv, h, "bytes outside partial bounding boxes", P8, "kB sent", median(sent) / 1e3,
                            full / 1e3, true, 0);
        row["note"] = "ranks 1..7 send their crop; without: whole windows";
        print(row);
        rows.push_back(row);
        // What the ranks with nothing to composite send (their whole window without the skip),
        // and what their render stage costs against the busy ranks'.
        json er = make_row(sub, nv, h, "empty ranks (module composites nothing)", P8, "kB sent by empty ranks",
                           empty_sent / 1e3, empty_full / 1e3, true, 0);
        er["empty_ranks"] = empty;
        er["render_ms_empty_busy"] = {median(ms_empty), median(ms_busy)};
        char note[128];
        std::snprintf(note, sizeof note, "%zu of 8 ranks empty; render %.2f ms (busy ranks %.2f ms)", empty.size(),
                      median(ms_empty), median(ms_busy));
        er["note"] = note;
        print(er);
        rows.push_back(er);
      }
    });
  }
  return rows;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"bench_leave_out: what each skip saves, measured with it and without it (results/leave_out.json)"};
  const auto root = sw::bench::repo_root();
  std::string data = (root.parent_path() / "shared" / "data").string();
  std::string out = (root / "results" / "leave_out.json").string();
  std::string datasets = "cthead,mrbrain,engine";
  int rounds = 7, engine_rounds = 5, size = 256;
  bool skip_engine = false, skip_serial = false;
  app.add_option("--data", data, "folder with the data sets' JSON sidecars");
  app.add_option("--datasets", datasets, "comma-separated subset of cthead,mrbrain,engine");
  app.add_option("--rounds", rounds, "interleaved A/B rounds per serial row");
  app.add_option("--engine-rounds", engine_rounds, "interleaved A/B rounds per engine row");
  app.add_option("--size", size, "image width and height");
  app.add_flag("--skip-engine", skip_engine, "serial renderer rows only");
  app.add_flag("--skip-serial", skip_serial, "engine rows only");
  app.add_option("--out", out, "JSON output");
  CLI11_PARSE(app, argc, argv);

  const std::vector<Subject> all = {{"cthead", "ct-bone"}, {"mrbrain", "mr-brain"}, {"engine", "engine"}};
  std::vector<Subject> subjects;
  for (const Subject& s : all)
    if (("," + datasets + ",").find("," + s.dataset + ",") != std::string::npos) subjects.push_back(s);

  auto t0 = Clock::now();
  json report;
  report["command"] = "bench_leave_out --datasets " + datasets + " --rounds " + std::to_string(rounds) +
                      " --engine-rounds " + std::to_string(engine_rounds) + " --size " + std::to_string(size);
  report["size"] = size;
  report["rounds"] = rounds;
  report["engine_rounds"] = engine_rounds;
  report["rows"] = json::array();
  if (!skip_serial)
    for (json& r : serial_part(data, subjects, size, rounds)) report["rows"].push_back(std::move(r));
  if (!skip_engine)
    for (json& r : engine_part(data, subjects, size, engine_rounds)) report["rows"].push_back(std::move(r));
  report["wall_s"] = ms_since(t0) / 1e3;
  std::ofstream(out) << report.dump(1) << "\n";
  std::printf("\nwrote %s (%.0f s)\n", out.c_str(), report["wall_s"].get<double>());
  return 0;
}
