// engine.cpp: data set residency, partition changes, the per-frame render and the reply.
#include "engine/engine.h"

#include <algorithm>
#include <chrono>
#include <climits>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <type_traits>
#include <variant>

#include "composite/compositor.h"
#include "distribution/home_slab.h"
#include "distribution/module_exchange.h"
#include "distribution/replica.h"
#include "engine/cost_projection.h"
#include "engine/frame_memory.h"
#include "io/volume_io.h"
#include "partition/column_cost.h"
#include "protocol/render_reply.h"
#include "render/classification.h"
#include "render/interpolated_slices.h"
#include "io/image_io.h"
#include "engine/module_render.h"
#include "view/factorization.h"
#include "view/turn_ahead.h"

namespace sw {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }
double now_s() { return std::chrono::duration<double>(Clock::now().time_since_epoch()).count(); }

// A failure on some ranks becomes the same ProtocolError on every rank:
// ranks exchange an error flag, and the first failing rank's message.
template <class Fn>
void collectively(Communicator& comm, const char* code, Fn fn) {
  std::string message;
  try {
    fn();
  } catch (const ProtocolError& e) {
    message = std::string(e.code) + "\x1f" + e.field + "\x1f" + e.what();
  } catch (const std::exception& e) {
    message = std::string(code) + "\x1f" + "dataset" + "\x1f" + e.what();
  }
  int64_t failed = message.empty() ? 0 : 1;
  if (comm.allreduce(failed, ReduceOp::max) == 0) return;
  // The lowest failing rank's message, to everybody.
  int64_t first = message.empty() ? comm.size() : comm.rank();
  first = comm.allreduce(first, ReduceOp::min);
  std::vector<uint8_t> bytes(message.begin(), message.end());
  comm.broadcast(bytes, static_cast<int>(first));
  std::string m(bytes.begin(), bytes.end());
  size_t a = m.find('\x1f'), b = m.find('\x1f', a + 1);
  throw ProtocolError(m.substr(0, a), m.substr(a + 1, b - a - 1), m.substr(b + 1));
}

// What a classification is built from: the TF, shading, the transparency threshold, the crop and clip.
// The TF's every field as its bytes (sizes before each list, so no two TFs share a key): the JSON
// form dumped every frame was 1.2-1.4% of both ranks' samples at P = 2 (perf, cthead 512 orbit).
// A field added to TransferFunction must be added here.
std::string classification_key_of(const Request& r) {
  std::string key;
  key.reserve(256);
  auto put = [&key](const auto& x) {
    static_assert(std::is_trivially_copyable_v<std::decay_t<decltype(x)>>);
    key.append(reinterpret_cast<const char*>(&x), sizeof x);
  };
  auto put_vec3 = [&](const Vec3& v) { put(v.x), put(v.y), put(v.z); };
  const TransferFunction& tf = r.tf;
  put(tf.name.size());
  key += tf.name;
  put(static_cast<int>(tf.domain));
  put(tf.opacity.size());
  for (const OpacityPoint& p : tf.opacity) put(p.value), put(p.alpha);
  put(tf.color.size());
  for (const ColorPoint& p : tf.color) put(p.value), put_vec3(p.rgb);
  put(tf.gradient_opacity.size());
  for (const GradientOpacityPoint& p : tf.gradient_opacity) put(p.value), put(p.factor);
  const Shading& s = tf.shading;
  put(s.enabled), put(s.ambient), put(s.diffuse), put(s.specular), put(s.shininess);
  put(s.lights.size());
  for (const Light& l : s.lights) put_vec3(l.direction), put(l.intensity);
  const bool shaded = r.shading.value_or(r.tf.shading.enabled);
  key += shaded ? "|s" : "|u";
  put(r.min_opacity);
  return key + "|" + region_key(r.crop, r.clip_planes);
}

}  // namespace

// Parts an axis the view does not use is encoded in, one part per frame (render_module()).
// 16: at 8, a part took 1-2 ms on a loaded host, a frame of CThead's 1-degree orbit 2.2x
// its median at P = 1; both axes are still whole 32 frames (degrees) into an orbit.
constexpr int kAxisParts = 16;

// Distributed residency, a view that keeps turning (place_modules_ahead()): how many frames ahead a turn
// to another principal axis is prepared for, and the largest share of that axis's modules one frame
// moves (the part is the rest over the frames left, at least 1/kAxisParts of them). Not sooner than the
// parts need (kAxisParts of them, and two frames to spare).
constexpr int kAheadFrames = kAxisParts + 4;
constexpr int kAheadLargestPart = 4;
// ... and only for views that turn by at most this many degrees a frame (a user dragging; a rotation
// the client plays). At 10 degrees a frame the next turn is never more than 9 frames on, each of them
// took a part, and the parts cost more than the turn they spared: pool_ab, 36 views at P = 2, orbit
// time 1.14x-1.22x, median frame 1.4x-1.9x the build that moves the modules at the turn. 4.5 rather than
// 3: an orbit about two axes at once (3 degrees azimuth and 2 elevation a frame, 3.6 in all) had its first
// turn to each axis move and encode the module at once (pool_ab --orbit twoaxis, P = 2, 256x256: slowest
// frame 34.6 / 76.7 / 89.8 ms, cthead / engine / mrbrain); with the parts 20.9 / 24.0 / 62.6 ms, the
// first pass 0.94x-1.20x as long, the next two 0.96x-1.12x, the median frame 1.02x-1.10x (the stores and
// encodings then hold the orbit, and an encoding that holds most of a module is not rebuilt in parts:
// ModuleRenderer::prepare_part).
constexpr double kAheadLargestStep = 4.5;

// Distributed residency, 1d-balanced: new strip shares move voxels only when the slowest
// rank's time is above this times the mean (plan_partition()'s hysteresis on the cut).
constexpr double kUrgentImbalance = 1.3;

// Voxel lines stored beyond a module's needs on each side (distributed residency, see
// place_modules()): at least 12, and an eighth of a module's share of the lines, so that
// the hysteresis lasts as many degrees of an orbit at any P (measured on CThead at P = 2:
// 12 lines repartitioned on 42 of 90 frames of a 1-degree orbit, 32 lines on 36; with the
// neighbouring slices stored too (layout_of) 15 of 90). The least a store keeps: with room in the memory
// limit it keeps what it held as well (EngineSettings::grow_stores, store_room()).
int store_margin(std::array<int, 3> dims, int ranks) {
  const int n = std::max({dims[0], dims[1], dims[2]});
  return std::max(12, n / (4 * ranks));
}

const std::vector<std::string>& residency_names() {
  static const std::vector<std::string> names = {"auto", "replicated", "distributed"};  // enum order
  return names;
}

const char* residency_name(Residency r) { return residency_names().at(static_cast<size_t>(r)).c_str(); }

Residency residency_from_name(const std::string& s) {
  const std::string& name = checked_name(s, residency_names(), "residency");
  return static_cast<Residency>(std::find(residency_names().begin(), residency_names().end(), name) -
                                residency_names().begin());
}

std::string auto_method(int ranks, int n_cut) {
  // Eq. (13) Lin-Yang-Chung: P > (-1 + sqrt(1 + 4n)) / 2 ~ sqrt(n) stops 1-D scaling.
  double bound = (-1 + std::sqrt(1.0 + 4.0 * n_cut)) / 2;
  return ranks <= bound ? "1d-balanced" : "2d-balanced";
}

// Dataset Definition: everything one data set keeps resident on this rank.
struct Engine::Dataset {
  std::string name;                       // data set name
  VolumeFileInfo info;                    // file layout
  Volume header;                          // dims, spacing, dtype, value_range (no voxels)
  ClassQuantizer quantizer;               // scalar -> class (global value range; placed for the TF where needed)
  double gradient_max = -1;               // largest gradient magnitude over the volume (-1: not yet needed)
  HomeSlab home;                          // this rank's z-slab: classes + normals
  std::unique_ptr<VolumeReplica> replica; // replicated residency: the whole volume and its encodings
  // Distributed residency, per principal axis: what this rank stores for that axis's module, every
  // rank's layout of it, its encoding and the strip shares it was laid out for. The axis in use always;
  // the others while the memory limit holds them (trim_axis_modules()): a turn back to an axis whose
  // stores still cover its modules then moves and encodes nothing. With one store, every turn moved
  // the module anew: cthead 256 at P = 2, 1-degree orbit, z -> x 15.5 MiB in 15.6 ms and the way back
  // 19.9 MiB, 13-14x the median frame.
  struct AxisModules {
    ModuleStore store;                    // this rank's voxels of the axis's module
    std::vector<StoreLayout> layouts;     // every rank's layout (empty layouts: nothing stored)
    ModuleRenderer renderer;              // the module's encoding
    std::vector<double> layout_shares;    // 1d-balanced: the shares the stores were last laid out for
    uint64_t last_used = 0;               // the engine's clock at the axis's last frame (alike on every rank)
    std::optional<CutAxis> cut;           // the cut its stores were first laid out for (partition_options())
    bool stored_ahead = false;            // place_modules_ahead(): stored for the turn it foresaw (alike on
                                          // every rank), then encoded a part a frame, for
    Partition ahead;                      //   that turn's partition
    ViewFactorization ahead_view;         //   and view
    size_t bytes() const { return store.bytes() + renderer.rle_bytes(); }
    bool holds() const { return last_used > 0; }
    void reset(int ranks) {
      store = ModuleStore{};
      layouts.assign(ranks, StoreLayout{});
      renderer.invalidate();
      layout_shares.clear();
      last_used = 0;
      cut.reset();
      stored_ahead = false;
    }
  };
  std::array<AxisModules, 3> axis_modules;
  ExchangeBuffers exchange;               // distributed residency: exchange scratch
  void reset_modules(int ranks) {
    for (AxisModules& a : axis_modules) a.reset(ranks);
  }
  // Drops every axis's modules but the most recently used one's; true when some were held (alike on
  // every rank: the axes' clocks are).
  bool drop_idle_axis_modules(int ranks) {
    int latest = 0;
    for (int k = 1; k < 3; ++k)
      if (axis_modules[k].last_used > axis_modules[latest].last_used) latest = k;
    bool dropped = false;
    for (int k = 0; k < 3; ++k)
      if (k != latest && axis_modules[k].holds()) axis_modules[k].reset(ranks), dropped = true;
    return dropped;
  }
  bool holds_modules() const {  // alike on every rank (the axes' clocks are)
    for (const AxisModules& a : axis_modules)
      if (a.holds()) return true;
    return false;
  }
  size_t module_bytes() const {
    size_t n = 0;
    for (const AxisModules& a : axis_modules) n += a.bytes();
    return n;
  }
  // Classification state.
  std::string classification_key;         // TF + shading + min opacity it was built for
  ClassificationTable table;              // classes -> opacity, colour
  EncodingKey encoding_key;               // the same, as the replica's encodings are keyed
  BlendMode blend = BlendMode::composite; // the blend mode the encodings keep voxels for (render/blend.h)
  std::array<std::vector<double>, 3> part_work;  // replicated: per slice of each axis, its encoding's work
  uint64_t part_work_version = 0;         //   estimate (render_module()'s parts), for this classification
  std::array<CostProjections, 3> axis_cost;  // replicated, P > 1: per axis encoded a part at a time, the
  std::array<uint64_t, 3> axis_cost_version{};  //   projections of its slices so far, for this classification
  std::array<std::shared_ptr<const ColumnCost>, 3> axis_table;  //   and the cut table (across v) of each
                                          //   axis's projections, held: other data sets' cuts do not drop it
  Vec3 last_view_dir;                     // unit viewing direction (voxel space) of the last collective frame
  int last_axis_k = -1;                   //   and its principal axis (-1: no such frame yet; render_module():
                                          //   which axis the view turns to)
  Mat3 last_rotation;                     //   and its rotation (distributed: place_modules_ahead())
  CostProjections cost;                   // non-transparent projections from the home slabs (all three)
  bool cost_valid = false;                // cost_in_use() matches classification_key
  uint64_t cost_version = 0;              // the classification cost_in_use() was made for
  int cost_axis = -1;                     // the principal axis whose projections the cuts use, axis_cost[cost_axis]
                                          // (from its encoding), or -1: `cost` (from the home slabs)
  // Not a copy: the turn to another axis copied its 0.5-0.8 MiB of projections, into a vector
  // that often had to grow (cthead 256 at P = 2: 128 page faults on rank 1's switch frame).
  const CostProjections& cost_in_use() const { return cost_axis >= 0 ? axis_cost[cost_axis] : cost; }
  ModuleRenderer renderer;                // replicated: module encoding for volume blocks, or while the
                                          // replica's encoding of a new axis is not ready
  uint64_t table_version = 0;             // bumped with every classification change
  FrameTables frame;                      // per-view tables (buffers reused)
  struct FrameKey {                       //   what `frame` was built for (render_module())
    uint64_t table_version = 0;
    BlendMode blend = BlendMode::composite;
    double sample_length = -1;
    Mat3 rotation;
    bool operator==(const FrameKey& o) const {
      return table_version == o.table_version && blend == o.blend && sample_length == o.sample_length &&
             rotation.m == o.rotation.m;
    }
  } frame_key;
  IntermediateImage partial;              // this rank's partial intermediate image (buffers reused)
  RowSpans partial_written;               // where `partial` may be non-zero (render_module_from's and
                                          //   ModuleRenderer::render's `written`); no rows: unknown
  CompositeContext compositing;           // compositor inputs, outputs and scratch (buffers reused)
  Image final_image;                      // rank 0: the final image with its background (buffers reused)
  std::vector<RankFrameStats> all_stats;  // rank 0: every rank's figures (buffers reused)
  // 1d-balanced: cost share per strip from the ranks' measured speeds, per principal axis (empty: equal
  // shares). A strip's time per non-transparent voxel follows the view (what lies in front, where rays
  // terminate): shares learned on one axis cut another badly (cthead 256 1-degree orbit at P = 2: z's
  // 0.33 / 0.67 on the first x frame gave rank 1 3.0 ms against rank 0's 0.9; x settles near 0.58 / 0.42).
  std::array<std::vector<double>, 3> strip_shares;
  // The shares stores laid out for a partition of `method` on `axis` record (AxisModules::layout_shares):
  // 1d-balanced's (equal ones until measured), none for other methods.
  std::vector<double> shares_laid_out(const std::string& method, int axis, int ranks) const {
    if (method != "1d-balanced") return {};
    return strip_shares[axis].empty() ? std::vector<double>(ranks, 1.0 / ranks) : strip_shares[axis];
  }
  bool urgent_rebalance = false;          //   the ranks' times differ by more than kUrgentImbalance
  int imbalanced_frames = 0;              //   rank 0: measured frames in a row that did
  uint64_t last_used = 0;                 // LRU clock
  size_t buffers_admitted = 0;            // largest frame_buffer_estimate admitted since the buffers were last
                                          // released (derived from requests only: the same on every rank)
  double load_ms = 0;                     // time the load took
  bool replicated() const { return replica != nullptr; }
  size_t data_bytes() const {
    return home.bytes() + module_bytes() + renderer.rle_bytes() + (replica ? replica->bytes() : 0);
  }
  size_t buffer_bytes() const { return held_bytes(partial) + held_bytes(compositing) + held_bytes(final_image); }
  // The cuts' inputs: the projections (the home slabs' and each axis's), the axes' cut tables and part
  // work. Not in data_bytes(), which admits frames and placements as before: cthead 256 at P = 2 holds
  // 2.8 MiB of them per rank with two axes encoded, 3.8 MiB with all three (of 131 MiB resident), which
  // resident_bytes had left out.
  size_t planning_bytes() const {
    size_t n = held_bytes(cost);
    for (int a = 0; a < 3; ++a)
      n += held_bytes(axis_cost[a]) + (axis_table[a] ? held_bytes(*axis_table[a]) : 0) +
           part_work[a].capacity() * sizeof(double);
    return n;
  }
  size_t bytes() const { return data_bytes() + buffer_bytes() + planning_bytes(); }
  void release_buffers() {
    release(partial);
    partial_written = RowSpans{};
    release(compositing);
    release(final_image);
    buffers_admitted = 0;
  }
};

// Frame Definition: what one render's stages hand each other on this rank.
struct Engine::Frame {
  Clock::time_point started;              // request start
  int64_t faults_before = 0;              // this thread's minor page faults at the start (RankFrameStats::page_faults)
  bool shaded = false;                    // gradient shading on
  RankFrameStats stats;                   // this rank's figures
  std::string method;                     // the partition method that ran (auto resolved)
  double encode_ms = 0;                   // rank 0: image encoding
  uint64_t bytes_before = 0;              // the communicator's bytes sent when the frame started
  bool new_classification = false;        // this frame changed the classification (stage 1)
};

namespace {

// The work of encoding each slice of the other two axes, estimated from an encoding of one axis:
// the slice's stored voxels (each stored, with its normal) plus a sixteenth of its voxels (the
// transparent ones are skipped a segment at a time, or read and dropped). From the runs alone: a
// run of line (j, k) over [begin, end) adds its length to slice j of axis_j and one to each slice
// i in [begin, end) of axis_i (a difference table, summed once), so the pass is over the runs, not
// the voxels (the cost projections it replaces took 2 ms of engine 256's second frame at P = 1).
// The gaps of fewer than kRunGapMerge voxels a run keeps count as stored: they are.
template <class Voxel>
std::array<std::vector<double>, 3> slice_work_of(const RleVolume<Voxel>& r, std::array<int, 3> dims) {
  std::array<std::vector<double>, 3> w;
  for (int a = 0; a < 3; ++a) w[a].assign(dims[a], double(dims[(a + 1) % 3]) * dims[(a + 2) % 3] / 16);
  std::vector<int64_t> starts(size_t(r.ni) + 1, 0);  // runs beginning minus runs ending at i
  std::vector<int64_t> per_j(r.nj, 0);                // stored voxels per j
  for (int k = r.k_begin; k < r.k_end; ++k)
    for (int j = r.j_begin; j < r.j_end; ++j) {
      const size_t l = r.line_index(j, k);
      for (uint32_t n = r.line_runs[l]; n < r.line_runs[l + 1]; ++n) {
        const Run& run = r.runs[n];
        per_j[j] += run.end - run.begin;
        ++starts[run.begin];
        --starts[run.end];
      }
    }
  int64_t open = 0;
  for (int i = 0; i < r.ni; ++i) w[r.axis_i][i] += double(open += starts[i]);
  for (int j = 0; j < r.nj; ++j) w[r.axis_j][j] += double(per_j[j]);
  return w;
}

std::array<std::vector<double>, 3> slice_work(const AnyRle& whole, std::array<int, 3> dims) {
  return std::visit([&](const auto& r) -> std::array<std::vector<double>, 3> {
    if constexpr (std::is_same_v<std::decay_t<decltype(r)>, std::monostate>)
      throw std::invalid_argument("slice_work: no encoding");
    else return slice_work_of(r, dims);
  }, whole);
}

// Decides where the data set's voxels live and builds the replica when it is
// replicated. The decision depends only on the dims and the settings, so every
// rank takes the same one.
template <class DatasetT>
void place_dataset(Communicator& comm, const EngineSettings& s, DatasetT& d) {
  const size_t limit = s.memory_limit_bytes;
  // The largest home slab: classes and normals, plus its two other axis orders when distributed.
  const size_t slab_voxels = size_t(home_slab(d.header.dims[2], comm.size(), 0).size() + 1) * d.header.dims[0] *
                             d.header.dims[1];
  const size_t slab_max = slab_voxels * (2 * sizeof(uint16_t) + 2 * sizeof(uint32_t) + sizeof(float));  // + values
  // A replica holds three axis orders and, at worst, three encodings as large.
  const size_t replica = 2 * VolumeReplica::bytes_for(d.header.dims);
  const bool replicate = s.residency == Residency::replicated ||
                         (s.residency == Residency::automatic && replica + slab_max <= limit);
  if (replicate) {
    d.replica = std::make_unique<VolumeReplica>(comm, d.home);
    return;
  }
  build_axis_orders(d.home);  // contiguous lines for the exchange, whatever the principal axis
  if (slab_max > limit)
    throw ProtocolError("bad_dataset", "dataset",
                        "data set '" + d.name + "' needs " + std::to_string(slab_max >> 20) +
                            " MiB per rank even distributed over " + std::to_string(comm.size()) +
                            " ranks, above the memory limit of " + std::to_string(limit >> 20) +
                            " MiB per rank (swpool --memory-limit-mb); add ranks or raise the limit");
}

}  // namespace

Engine::Engine(Communicator& comm, EngineSettings settings)
    : comm_(comm), settings_(std::move(settings)), started_at_(now_s()) {}
Engine::~Engine() = default;
int Engine::rank() const { return comm_.rank(); }
int Engine::ranks() const { return comm_.size(); }

Engine::Dataset& Engine::resident(const std::string& name, int slice_samples) {
  // Interpolated slices (render/interpolated_slices.h) make a data set of their own, read from the
  // same file: every partition method and residency then renders it as it renders any volume.
  const std::string file_name = name;
  std::string key = name;
  if (slice_samples > 1) {
    Vec3 spacing;
    auto base = datasets_.find(name);
    if (base != datasets_.end()) spacing = base->second->header.spacing;
    else collectively(comm_, "bad_dataset", [&] { spacing = read_volume_info(settings_.catalog.resolve(name)).spacing; });
    slice_samples = effective_slice_samples(spacing, slice_samples);
    if (slice_samples > 1) key = name + "@slice_samples=" + std::to_string(slice_samples);
  }
  auto it = datasets_.find(key);
  if (it != datasets_.end()) {
    if (!comm_.is_alone()) it->second->last_used = ++clock_;  // a batch keeps every rank's clock alike itself
    return *it->second;
  }
  auto t0 = Clock::now();
  auto ds = std::make_unique<Dataset>();
  ds->name = key;
  const int P = comm_.size(), me = comm_.rank();
  std::string raw_path;
  size_t offset = 0;
  Volume values;
  std::vector<uint16_t> normals;  // interpolated slices: their shading normals (interpolated_normals)
  SlabRange range;
  int za = 0;
  collectively(comm_, "bad_dataset", [&] {
    std::string path = settings_.catalog.resolve(file_name);
    ds->info = read_volume_info(path);
    // Rank 0 decompresses a gzip payload once; the others wait, then seek into it.
    if (me == 0) raw_path = raw_payload_path(ds->info, settings_.cache_dir, &offset);
  });
  collectively(comm_, "bad_dataset", [&] {
    if (me != 0) raw_path = raw_payload_path(ds->info, settings_.cache_dir, &offset);
    const int axis = coarsest_axis(ds->info.spacing);
    const int nz = interpolated_dims(ds->info.dims, axis, slice_samples)[2];
    range = home_slab(nz, P, me);
    za = std::max(0, range.z_begin - 1);
    const int zb = std::min(nz, range.z_end + 1);
    if (range.size() > 0 && slice_samples == 1) values = read_slab(ds->info, raw_path, offset, za, zb);  // own slab + halo only
    if (range.size() > 0 && slice_samples > 1) {  // the file slices the interpolated slab + halo lies between
      int src_begin = 0, src_end = 0;
      source_slices(axis, slice_samples, ds->info.dims[2], za, zb, &src_begin, &src_end);
      values = interpolate_slices(read_slab(ds->info, raw_path, offset, src_begin, src_end), src_begin, axis,
                                  slice_samples, za, zb);
      // Shading normals: the file's gradients interpolated (one more source slice each side).
      source_normal_slices(axis, slice_samples, ds->info.dims[2], range.z_begin, range.z_end, &src_begin, &src_end);
      normals = interpolated_normals(read_slab(ds->info, raw_path, offset, src_begin, src_end), src_begin,
                                     ds->info.dims[2], axis, slice_samples, range.z_begin, range.z_end);
    }
    if (slice_samples > 1) {  // from here on the data set is the interpolated volume
      ds->info.dims = interpolated_dims(ds->info.dims, axis, slice_samples);
      ds->info.spacing[axis] /= slice_samples;
    }
  });
  // Global value range: min/max over the ranks' own slices.
  double lo = INFINITY, hi = -INFINITY;
  const size_t slice = size_t(ds->info.dims[0]) * ds->info.dims[1];
  for (size_t n = slice * (range.z_begin - za); n < slice * (range.z_end - za) && range.size() > 0; ++n) {
    lo = std::min(lo, double(values.data[n]));
    hi = std::max(hi, double(values.data[n]));
  }
  lo = comm_.allreduce(lo, ReduceOp::min);
  hi = comm_.allreduce(hi, ReduceOp::max);
  ds->header.dims = ds->info.dims;
  ds->header.spacing = ds->info.spacing;
  ds->header.dtype = ds->info.dtype;
  ds->header.value_range = {lo, hi};
  ds->header.name = key;
  ds->quantizer = make_quantizer(ds->header);
  if (range.size() > 0) {
    ds->home = classify_slab(std::move(values), za, ds->info.dims, range, ds->quantizer);
    if (!normals.empty()) ds->home.normals = std::move(normals);  // interpolated slices'
  } else {
    ds->home.range = range;
    ds->home.dims = ds->info.dims;
  }
  ds->reset_modules(P);
  place_dataset(comm_, settings_, *ds);
  ds->load_ms = ms_since(t0);
  ds->last_used = ++clock_;
  Dataset& ref = *ds;
  datasets_[key] = std::move(ds);
  evict_over_limit(key);
  return ref;
}

void Engine::evict_over_limit(const std::string& keep, size_t keep_buffers) {
  // Decided on the largest rank's usage, so every rank evicts the same sets. The least
  // recently used data set gives back its image buffers first (cheap to make again), then
  // its voxels; `keep` counts its voxels and the buffers its next frame was admitted with.
  while (datasets_.size() > 1) {
    int64_t mine = static_cast<int64_t>(keep_buffers);
    for (const auto& [n, d] : datasets_) mine += static_cast<int64_t>(n == keep ? d->data_bytes() : d->bytes());
    if (comm_.allreduce(mine, ReduceOp::max) <= static_cast<int64_t>(settings_.memory_limit_bytes)) return;
    auto lru = datasets_.end();
    for (auto it = datasets_.begin(); it != datasets_.end(); ++it)
      if (it->first != keep && (lru == datasets_.end() || it->second->last_used < lru->second->last_used)) lru = it;
    if (lru == datasets_.end()) return;
    // Its buffers, then its turns' room (the other axes' modules), then its modules in use (distributed:
    // they grow into the room the limit leaves, and a data set loaded beside them evicted the first one
    // whole, where its slab alone would have stayed; its next frame moves its modules again), then all of it.
    Dataset& d = *lru->second;
    if (d.buffers_admitted > 0) d.release_buffers();
    else if (d.drop_idle_axis_modules(comm_.size())) continue;
    else if (d.holds_modules()) d.reset_modules(comm_.size());
    else datasets_.erase(lru);
  }
}

// Before a frame's buffers grow: its estimate must fit in the memory limit beside its data
// set (the other data sets' buffers and voxels are given back as needed); else the request is
// refused, naming the limit. Buffers far larger than the frame needs are released first, so one
// large frame does not keep its memory for the small ones after it.
void Engine::admit_buffers(Dataset& d, const Request& r) {
  if (comm_.is_alone()) return;  // a batch's frames: admitted by renders_alone and handle_alone, alike on every rank
  const size_t need = frame_buffer_estimate(r.view.width, r.view.height, r.format, d.header.dims, comm_.size());
  if (need * 16 < d.buffers_admitted) d.release_buffers();
  if (need <= d.buffers_admitted) return;  // the buffers held cover it: nothing to agree on
  const size_t limit = settings_.memory_limit_bytes;
  size_t data = static_cast<size_t>(comm_.allreduce(static_cast<int64_t>(d.data_bytes()), ReduceOp::max));
  if (data + need > limit && d.drop_idle_axis_modules(comm_.size()))  // room kept for turns gives way to a frame
    data = static_cast<size_t>(comm_.allreduce(static_cast<int64_t>(d.data_bytes()), ReduceOp::max));
  if (data + need > limit)
    throw ProtocolError("too_large", "width",
                        "a " + std::to_string(r.view.width) + "x" + std::to_string(r.view.height) + " " +
                            format_wire_name(r.format) + " frame needs about " + std::to_string(need >> 20) +
                            " MiB per rank for its image buffers; beside data set '" + d.name + "' (" +
                            std::to_string(data >> 20) + " MiB per rank) that exceeds the memory limit of " +
                            std::to_string(limit >> 20) +
                            " MiB per rank (swpool --memory-limit-mb); ask for a smaller width and height");
  d.buffers_admitted = need;
  evict_over_limit(d.name, need);
}

Reply Engine::handle(const Request& r) {
  Reply out;
  try {
    switch (r.type) {
      case RequestType::render: return render(r);
      case RequestType::status: return status(r);
      case RequestType::load: {
        auto t0 = Clock::now();
        Dataset& d = resident(r.dataset);
        out.header = ok_reply(r.id, r.type);
        out.header["dataset"] = d.name;
        out.header["load_ms"] = ms_since(t0);
        return out;
      }
      case RequestType::unload: {
        // Every rank drops the same set (the request is broadcast): memory and buffers go back.
        out.header = ok_reply(r.id, r.type);
        out.header["dataset"] = r.dataset;
        bool unloaded = datasets_.erase(r.dataset) > 0;
        for (auto d = datasets_.begin(); d != datasets_.end();)  // and its interpolated-slice variants
          if (d->first.rfind(r.dataset + "@", 0) == 0) d = datasets_.erase(d), unloaded = true;
          else ++d;
        out.header["unloaded"] = unloaded;
        return out;
      }
      case RequestType::ping:
      case RequestType::shutdown:
        out.header = ok_reply(r.id, r.type);
        out.header["ranks"] = comm_.size();
        return out;
    }
  } catch (const ProtocolError& e) {
    out.header = error_reply(r.id, e);
  } catch (const std::exception& e) {
    out.header = error_reply(r.id, ProtocolError("internal", "", e.what()));
  }
  return out;
}

bool Engine::renders_alone(const Request& r) const {
  if (r.type != RequestType::render || comm_.size() < 2) return false;
  if (r.method != kAutoMethod || r.grid || r.compositing != "automatic") return false;  // asked for a parallel layout
  if (r.slice_samples > 1) return false;  // an interpolated-slice data set: rendered together (resident())
  auto it = datasets_.find(r.dataset);
  if (it == datasets_.end() || !it->second->replicated()) return false;
  const Dataset& d = *it->second;
  if (r.blend != d.blend || classification_key_of(r) != d.classification_key) return false;  // encodings to build
  // The axis the view uses must be encoded: a rank alone never encodes (every rank holds the same encodings).
  const ViewFactorization f = factorize(image_from_voxel(r.view, d.header.dims, d.header.spacing), d.header.dims,
                                        d.header.spacing);
  if (!d.replica->encoding(f.axis_k, d.table_version)) return false;
  // One rank's buffers for the whole frame must fit beside the data set (admit_buffers' rule).
  return d.data_bytes() + frame_buffer_estimate(r.view.width, r.view.height, r.format, d.header.dims, 1) <=
         settings_.memory_limit_bytes;
}

Reply Engine::handle_alone(const std::vector<Request>& batch) {
  note_alone(batch);
  const int me = comm_.rank();
  if (me >= static_cast<int>(batch.size())) return {};
  return render_alone(batch[me], batch.size());
}

void Engine::note_alone(const std::vector<Request>& batch) {
  // Every rank's LRU clock and buffer admissions move alike, as if each rank had
  // rendered every frame of the batch alone: the next collective decisions agree.
  for (const Request& r : batch) {
    Dataset& d = *datasets_.at(r.dataset);
    d.last_used = ++clock_;
    d.buffers_admitted = std::max(
        d.buffers_admitted, frame_buffer_estimate(r.view.width, r.view.height, r.format, d.header.dims, 1));
  }
}

Reply Engine::render_alone(const Request& r, size_t frames) {
  const int me = comm_.rank();  // the pool's rank (alone, the communicator says 0)
  SwitchableComm::AloneScope alone(comm_);
  Reply out = handle(r);
  if (out.header.value("ok", false)) out.header["batch"] = {{"frames", frames}, {"slot", me}};
  return out;
}

Reply Engine::status(const Request& r) {
  Reply out;
  out.header = ok_reply(r.id, r.type);
  out.header["ranks"] = comm_.size();
  nlohmann::json list = nlohmann::json::array();
  for (const auto& [name, d] : datasets_) {
    int64_t bytes = comm_.allreduce(static_cast<int64_t>(d->bytes()), ReduceOp::sum);
    int64_t buffers = comm_.allreduce(static_cast<int64_t>(d->buffer_bytes()), ReduceOp::max);  // per rank
    list.push_back({{"name", name}, {"dims", d->header.dims}, {"bytes", bytes}, {"buffer_bytes", buffers},
                    {"load_ms", d->load_ms},
                    {"residency", d->replicated() ? "replicated" : "distributed"}});
  }
  out.header["datasets"] = list;
  out.header["requests_served"] = clock_;
  out.header["uptime_s"] = now_s() - started_at_;
  out.header["memory_limit_bytes"] = settings_.memory_limit_bytes;
  return out;
}

// A render is six stages; each is collective and reads what the previous ones left in `fr`.
Reply Engine::render(const Request& r) {
  Frame fr;
  fr.started = Clock::now();
  fr.faults_before = thread_minor_faults();
  fr.stats.started_ms = std::chrono::duration<double, std::milli>(fr.started.time_since_epoch()).count();
  Dataset& d = resident(r.dataset, r.slice_samples);
  admit_buffers(d, r);
  const uint64_t bytes_before = fr.bytes_before = comm_.bytes_sent();
  auto t0 = Clock::now();
  const uint64_t version = d.table_version;
  update_classification(d, r);
  fr.new_classification = d.table_version != version;
  fr.stats.classify_ms = ms_since(t0);
  t0 = Clock::now();
  const ViewFactorization f = factorize(image_from_voxel(r.view, d.header.dims, d.header.spacing), d.header.dims,
                                        d.header.spacing);
  fr.shaded = !is_projection(r.blend) && r.shading.value_or(r.tf.shading.enabled);
  std::string method;
  const Partition part = plan_partition(d, r, f, fr, &method);
  fr.stats.plan_ms = ms_since(t0);
  place_modules(d, part, f, fr);
  render_module(d, r, part, f, fr);
  place_modules_ahead(d, r, f, fr);
  composite_frame(d, r, part, f, fr);
  fr.stats.bytes_sent = static_cast<int64_t>(comm_.bytes_sent() - bytes_before);
  fr.method = std::move(method);
  return reply(d, r, part, f, fr);
}

// Stage 1: classification, re-built only when the TF, shading or threshold changed.
void Engine::update_classification(Dataset& d, const Request& r) {
  if (r.blend != d.blend) d.classification_key.clear();  // each blend mode encodes its own voxels
  d.blend = r.blend;
  const bool shaded = r.shading.value_or(r.tf.shading.enabled);
  std::string key = classification_key_of(r);
  const std::string approximate_key = key + "|approximate";  // built on the previous TF's classes
  if (key == d.classification_key || (r.interactive && approximate_key == d.classification_key)) return;
  if (!r.tf.gradient_opacity.empty() && d.gradient_max < 0) {
    const HomeSlab& h = d.home;
    const double mine = h.range.size() ? max_gradient_slab(h.values, h.values_z0, h.dims[2], h.range.z_begin,
                                                           h.range.z_end) : 0.0;
    d.gradient_max = comm_.allreduce(mine, ReduceOp::max);
  }
  // Classes placed for the TF, or with gradient bins, change with it (classification.h):
  // the home slabs classify again and the replica or the module stores are rebuilt.
  ClassQuantizer q = make_quantizer(d.header, r.tf, d.gradient_max);
  // While the user drags (interactive frames) the classes placed for the previous TF stay and
  // the new TF is evaluated at them (a new narrow feature may show only at rest); the still
  // frame that follows classifies again. On the bunny a breakpoint move costs 411 ms with the
  // reclassification, 42 ms without (bench_classification).
  const bool approximate = r.interactive && !(q == d.quantizer) && q.has_gradient() == d.quantizer.has_gradient();
  if (approximate) key = approximate_key;
  if (!(q == d.quantizer) && !approximate) {
    d.quantizer = std::move(q);
    reclassify_slab(d.home, d.quantizer);
    if (d.replicated()) {
      d.replica.reset();
      d.replica = std::make_unique<VolumeReplica>(comm_, d.home);
    } else {
      build_axis_orders(d.home);
      d.reset_modules(comm_.size());  // every module is sent again
    }
    d.renderer.invalidate();
  }
  d.table = build_classification_table(r.tf, d.header, d.quantizer, shaded);
  // Crop and clip act in the encodings only (crop_clip.h): a change re-encodes, the classes stay.
  d.table.region = VoxelRegion(d.header.dims, d.header.spacing, r.crop, r.clip_planes);
  d.classification_key = std::move(key);
  d.cost_valid = false;
  ++d.table_version;
  d.encoding_key = EncodingKey{d.table_version, d.table.alpha, r.min_opacity, shaded, d.table.region};
  // A projection mode keeps the voxels that can change its projection, unshaded (render/blend.h).
  const VoxelVisibility visible = blend_visibility(r.blend, d.table, r.min_opacity);
  d.encoding_key.alpha = visible.alpha;
  d.encoding_key.min_opacity = visible.min_opacity;
  d.encoding_key.keep_footprint = visible.keep_footprint;
  d.encoding_key.shaded = d.encoding_key.shaded && !is_projection(r.blend);
}

// The options plan_partition() cuts view factorization f with, once the cost projections are in place.
PartitionOptions Engine::partition_options(const Dataset& d, const Request& r, const ViewFactorization& f,
                                           const std::string& method) const {
  PartitionOptions popt;
  popt.ranks = comm_.size();
  popt.grid = r.grid;
  popt.strip_shares = d.strip_shares[f.axis_k];
  // Distributed: the cut the axis's stores were laid out for, while they are held. The larger shear
  // changes sides within an axis as a view turns (a 10-degree orbit: on 2 to 4 of its 36 views), and each
  // change made the module's stores other shapes (whole lines along the other axis) and its encoding not
  // comparable: the stores moved and the whole module was encoded again on views that needed nothing new.
  const std::optional<CutAxis>& held = d.axis_modules[f.axis_k].cut;  // set while the axis's stores are held
  if (!d.replicated() && held) popt.cut_axis = *held;
  if (method.find("balanced") == std::string::npos || comm_.size() == 1) return popt;
  popt.cost = &d.cost_in_use();
  // The pool cuts on the non-transparent count, on the paper's cut axis (the larger shear), with the
  // ranks' measured speeds as strip shares: the time model (time_cost.h) has no early-termination
  // estimate for a pool frame, and its cuts left rank 0 60% of the composited samples at ERT 0.95
  // (cthead 256, P = 2: render 2.5 against 1.5 ms, the plan stage 0.8-2.3 ms instead of 0.2, and a
  // cut across the other axis 1.6-3.8 ms of compositing). bench_scaling measures the time model.
  popt.time_model = false;
  // The cut axis. Replicated, across v: each rank then composites whole rows (voxel lines j) of
  // its strip. Cut across u, both ranks walk every line and row of every slice for half its
  // pixels, and the render's cost is in its lines and rows (a line fetch and a row composite
  // cost some 300 instructions each, against about 13 a voxel): engine 512 static at P = 2
  // rendered 3.55 + 2.96 ms against P = 1's 4.62 with cuts across u (its larger shear),
  // 2.61 + 2.76 across v. Distributed keeps the paper's axis (the larger shear), which the
  // module stores and their margins were measured with.
  popt.cut_axis = d.replicated() ? CutAxis::v : popt.cut_axis.value_or(default_cut_axis(f));
  return popt;
}

// Stage 2: the partition (with the cost projection for the work-balanced methods).
Partition Engine::plan_partition(Dataset& d, const Request& r, const ViewFactorization& f, Frame& fr,
                                 std::string* method) {
  *method = r.method == kAutoMethod ? auto_method(comm_.size(), f.nj) : r.method;
  // One rank has one module whatever the cuts: the cost projection would buy nothing.
  if (method->find("balanced") != std::string::npos && comm_.size() > 1) {
    if (d.replicated() && !d.encoding_key.keep_footprint) {
      // Replicated: the projections come from the encoding of the axis in use, which every rank
      // holds whole after encoding it together (its share of the slices, the slabs swapped), and
      // which the render needs anyway: it is encoded here, first, and the render encodes the other
      // two axes. The encoding's stored voxels are the mask's, so the cuts are those the home slabs'
      // projection gave, for a pass over the stored voxels (CThead ct-bone 0.5 M) instead of every
      // voxel of the home slab and an allreduce of the three tables (7.3 ms at P = 2 on a TF edit).
      //
      // A new classification's frame (a TF editor dragging makes one after another) cuts on
      // the previous classification's projections when they are of this axis (cuts only
      // balance the work: any cuts give the same image, and the next point of a drag moves
      // the costs a little), and shares the axis's slices between the ranks by their work
      // in them: the 1.3 ms pass and the ranks' uneven halves (CThead x: 3.2 against 1.7 ms
      // of encoding) were on that frame's path at P = 2.
      // (For 8 classifications at most: then the cost is made again.)
      const bool previous = d.cost_axis == f.axis_k && !d.cost_in_use().along[(f.axis_k + 1) % 3].empty() &&
                            d.table_version - d.cost_version < 8;
      const AnyRle* whole = d.replica->encoding(f.axis_k, d.table_version);
      if (!whole) {
        std::vector<double> work;  // per slice of the axis: its non-transparent voxels and a sixteenth of the rest
        if (previous) {
          const int nk = f.nk, nj = f.nj;
          work.assign(nk, double(f.ni) * nj / 16);
          for (int k = 0; k < nk; ++k)
            for (int j = 0; j < nj; ++j) work[k] += double(d.cost_in_use().line(f.axis_k, k, f.axis_j, j));
        }
        auto te = Clock::now();
        whole = &d.replica->encode_together(comm_, f.axis_k, d.encoding_key, previous ? &work : nullptr);
        fr.stats.encode_rle_ms += ms_since(te);
        fr.stats.reencoded = 1;
      }
      if ((!d.cost_valid || d.cost_axis != f.axis_k) && !(fr.new_classification && previous)) {
        // An axis encoded a part at a time has its projections made with its parts (render_module()),
        // and its cuts' table with its last part (encode_axis_part()). Each axis's projections keep
        // their id while their counts stand: the cuts' tables are kept by it (column_cost.h), so a
        // turn to an axis, or back, finds its table without comparing the counts whole.
        if (d.axis_cost_version[f.axis_k] != d.table_version || d.axis_cost[f.axis_k].id == 0) {
          d.axis_cost[f.axis_k] = cost_projections_from_encoding(*whole, d.header.dims,
                                                                 static_cast<uint16_t>(d.encoding_key.alpha.size()));
          d.axis_cost[f.axis_k].id = new_cost_projections_id();
          d.axis_cost_version[f.axis_k] = d.table_version;
        }
        d.cost_valid = true;  // cost_in_use(): axis_cost[f.axis_k], with its id
        d.cost_axis = f.axis_k;
        d.cost_version = d.table_version;
      }
    } else if (!d.cost_valid || d.cost_axis >= 0) {
      d.cost = gather_cost_projections(comm_, d.home, d.encoding_key.alpha, d.encoding_key.min_opacity,
                                       &d.table.region);
      d.cost.id = new_cost_projections_id();
      d.cost_valid = true;
      d.cost_axis = -1;
    }
  }
  PartitionOptions popt = partition_options(d, r, f, *method);
  try {
    Partition part = make_partition(*method, f, popt);
    if (*method == "1d-balanced" && popt.cost && d.cost_axis == f.axis_k && popt.cut_axis == CutAxis::v) {
      std::shared_ptr<const ColumnCost>& t = d.axis_table[f.axis_k];  // the table just cut on (found by id)
      const std::shared_ptr<const ColumnCost> used = shared_column_cost_for(f, CutAxis::v, popt.cost);
      if (t != used) t = used;
    }
    // Distributed, hysteresis on the cut: shares that moved since the stores were laid out
    // (rebalance_strips) would move voxels; while the ranks' times differ by less than
    // kUrgentImbalance, the cuts of those shares are kept when the stores hold them and the
    // new ones' are not (a view that does not move then moves nothing: measured, following
    // the shares moved 0.7-1.7 MiB on 3-7 of 20 static frames of CThead 256 at P = 2).
    const std::vector<double>& laid_out = d.axis_modules[f.axis_k].layout_shares;
    if (!d.replicated() && comm_.size() > 1 && !d.urgent_rebalance && !laid_out.empty() &&
        popt.strip_shares != laid_out && !stores_cover(d, part, f)) {
      popt.strip_shares = laid_out;
      Partition kept = make_partition(*method, f, popt);
      if (stores_cover(d, kept, f)) return kept;
    }
    return part;
  } catch (const std::invalid_argument& e) {
    throw ProtocolError("invalid_request", r.grid ? "grid" : "method", e.what());
  }
}

// True when every rank's store holds what its module of `part` needs (distributed).
bool Engine::stores_cover(const Dataset& d, const Partition& part, const ViewFactorization& f) const {
  const std::vector<StoreLayout>& layouts = d.axis_modules[f.axis_k].layouts;
  if (layouts.size() != part.modules.size()) return false;
  for (size_t q = 0; q < part.modules.size(); ++q)
    if (!covers(layouts[q], layout_of(part.modules[q], part, f, 0, &d.table.region))) return false;
  return true;
}

// Stage 3: each rank gets the voxels of its module. A replica holds them all
// already; the distributed residency exchanges what changed.
void Engine::place_modules(Dataset& d, const Partition& part, const ViewFactorization& f, Frame& fr) {
  if (d.replicated()) return;
  auto t0 = Clock::now();
  if (!settings_.leave_out.unchanged_modules) d.reset_modules(comm_.size());  // benchmark and tests: all sent again
  Dataset::AxisModules& a = d.axis_modules[f.axis_k];
  if (!a.holds()) {  // a module comes in whole: make room for it first, as large as the largest held
    size_t largest = 0;
    for (const Dataset::AxisModules& held : d.axis_modules) largest = std::max(largest, held.bytes());
    trim_axis_modules(d, f.axis_k, largest);
  }
  a.last_used = clock_;
  if (!a.cut) a.cut = part.cut_axis;
  const ExchangeResult x = exchange_modules(comm_, d.home, part, f, store_budget(d, f.axis_k), a.layouts, a.store,
                                            d.exchange, &d.table.region);  // cropped: never moved
  // The module renderer's encoding stays valid: a voxel's class and normal do not
  // depend on which store holds it, and it re-encodes by itself the slices whose
  // needs left its lines (render_module(): it keeps only lines the store holds).
  if (x.repartitioned) {
    a.layout_shares = d.shares_laid_out(part.method, f.axis_k, comm_.size());  // the shares it was cut with
    a.stored_ahead = false;
  }
  fr.stats.repartitioned = x.repartitioned;
  fr.stats.bytes_moved = static_cast<int64_t>(x.bytes_sent);
  fr.stats.repartition_ms = ms_since(t0);
}

// Distributed: drops the other axes' modules, least recently used first, while the largest rank's
// usage is above the memory limit: this data set's voxels, planning inputs and buffers (at least what
// its frames were admitted with, admit_buffers()), and every other data set's bytes (evict_over_limit()).
// Decided on the largest rank, so every rank drops the same axes and their layouts stay every rank's
// knowledge. `incoming`: bytes about to be added (a module that comes in whole).
void Engine::trim_axis_modules(Dataset& d, int axis_in_use, size_t incoming) {
  while (true) {
    int lru = -1;
    for (int k = 0; k < 3; ++k)
      if (k != axis_in_use && d.axis_modules[k].holds() &&
          (lru < 0 || d.axis_modules[k].last_used < d.axis_modules[lru].last_used))
        lru = k;
    if (lru < 0) return;
    if (comm_.allreduce(usage_with(d, incoming), ReduceOp::max) <= static_cast<int64_t>(settings_.memory_limit_bytes))
      return;
    d.axis_modules[lru].reset(comm_.size());
  }
}

// Distributed (StoreBudget::room, collective): the bytes every rank may still add to the modules of the
// axis in use, so that they keep what they store: the memory limit less the largest rank's usage and,
// per principal axis whose modules are not held, as many bytes as this axis's (growing one axis must not
// take the room a turn to another needs; trim_axis_modules() would then drop them at every turn).
// What axis `axis`'s stores may hold beyond their modules' needs: the margin, and while
// EngineSettings::grow_stores, what they hold as well within store_room(). A repartition's and the moves
// ahead of a turn alike.
StoreBudget Engine::store_budget(const Dataset& d, int axis) {
  StoreBudget budget{store_margin(d.header.dims, comm_.size()), {}};
  if (settings_.grow_stores) budget.room = [this, &d, axis] { return store_room(d, axis); };
  return budget;
}

int64_t Engine::store_room(const Dataset& d, int axis_in_use) {
  size_t reserve = 0;
  for (int k = 0; k < 3; ++k)
    if (k != axis_in_use && !d.axis_modules[k].holds()) reserve += d.axis_modules[axis_in_use].bytes();
  return static_cast<int64_t>(settings_.memory_limit_bytes) - comm_.allreduce(usage_with(d, reserve), ReduceOp::max);
}

int64_t Engine::usage_with(const Dataset& d, size_t incoming) const {
  int64_t mine = static_cast<int64_t>(incoming + d.data_bytes() + std::max(d.buffers_admitted, d.buffer_bytes()) +
                                      d.planning_bytes());
  for (const auto& [name, e] : datasets_)
    if (e.get() != &d) mine += static_cast<int64_t>(e->bytes());
  return mine;
}

ModuleRenderOptions Engine::module_options(const Dataset& d, const Request& r, const Frame& fr) const {
  ModuleRenderOptions mopt;
  mopt.ert_threshold = r.ert;
  mopt.min_opacity = r.min_opacity;
  mopt.shading = fr.shaded;
  mopt.blend = r.blend;
  mopt.halo_margin = store_margin(d.header.dims, comm_.size());  // encode what is stored: it survives the same steps
  return mopt;
}

ModuleVoxels Engine::module_voxels(const Dataset& d, const Partition& part, int axis_k) const {
  ModuleVoxels voxels;
  voxels.dims = d.header.dims;
  if (d.replicated()) {
    voxels.line_source = d.replica->line_source(axis_k);
    return voxels;
  }
  const ModuleStore& store = d.axis_modules[axis_k].store;
  voxels.line_source = store.line_source();
  voxels.stored_lines = [&l = store.layout, cut_u = part.cut_axis == CutAxis::u](int k) {
    if (k < l.k_begin || k >= l.k_end) return Range{};
    const SliceRect& s = l.rects[k - l.k_begin];
    return s.voxels() == 0 ? Range{} : cut_u ? Range{s.i0, s.i1} : Range{s.j0, s.j1};
  };
  return voxels;
}

// Stage 4: this rank's module into its partial intermediate image.
void Engine::render_module(Dataset& d, const Request& r, const Partition& part, const ViewFactorization& f,
                           Frame& fr) {
  const ModuleRenderOptions mopt = module_options(d, r, fr);
  auto t0 = Clock::now();
  // The per-view tables follow the classification, the blend mode, the sample length and the
  // rotation only: a view that does not move keeps them (every rank rebuilt them every frame:
  // 1.5% of P = 1's samples and 3% of P = 2's in a perf of the 512 static row).
  const Dataset::FrameKey key{d.table_version, r.blend, f.sample_length, r.view.world_from_volume_rotation()};
  if (!(key == d.frame_key)) {
    if (is_projection(r.blend)) build_projection_tables(r.blend, d.table, &d.frame);
    else build_frame_tables(d.table, f.sample_length, key.rotation, &d.frame);
    d.frame_key = key;
  }
  // The partial image sized once for any view of the data set (its intermediate image is at most
  // frame_buffer_estimate()'s side x side), so that no later frame, an axis switch included, grows it.
  {
    std::array<int, 3> n = d.header.dims;
    std::sort(n.begin(), n.end());
    d.partial.prepare(n[2] + n[1] + 2, n[2] + n[1] + 2, 4);
  }
  ModuleRenderStats mst;
  const AnyRle* whole = nullptr;
  if (d.replicated() && renders_from_whole_encoding(part)) {
    encode_replica_axes(d, f, fr);
    whole = d.replica->encoding(f.axis_k, d.table_version);
  }
  if (whole) {
    render_module_from(*whole, f, part, comm_.rank(), d.table, d.frame, mopt, d.partial, &mst, &d.partial_written);
  } else {
    const ModuleVoxels voxels = module_voxels(d, part, f.axis_k);
    ModuleRenderer& renderer = d.replicated() ? d.renderer : d.axis_modules[f.axis_k].renderer;
    // With what it wrote, as render_module_from: distributed, each frame cleared the whole window and
    // the merge warp walked every pixel of it.
    renderer.render(f, part, comm_.rank(), voxels, d.table, d.table_version, d.frame, mopt, d.partial, &mst,
                    &d.partial_written);
    fr.stats.encode_rle_ms += mst.encode_ms;
    fr.stats.reencoded = fr.stats.reencoded || mst.encoded;
    // Once the module's encoding is built: a frame that moved voxels or classified again may have grown
    // what this axis holds beside the others' (both collective, so every rank takes part).
    if (!d.replicated() && (fr.stats.repartitioned || fr.new_classification)) trim_axis_modules(d, f.axis_k);
  }
  fr.stats.render_ms = ms_since(t0);
  fr.stats.voxels = part.modules[comm_.rank()].voxel_count;
  fr.stats.voxels_composited = static_cast<int64_t>(mst.voxels_composited);
}

// Stage 4b (distributed): the modules of the principal axis the view turns to next, a part a frame.
// A view that keeps turning as it did since the last frame (view/turn_ahead.h), by at most
// kAheadLargestStep degrees a frame, turns to another axis `turn.frames` frames on; that frame's partition
// (the method, options and strip shares its plan will have) gives every rank's layout of that axis's
// modules. Each frame then moves the next part of them (a range of slices: splice_layout) and encodes
// what the parts have stored (ModuleRenderer::prepare_part), so that the frame which turns finds them
// stored and encoded (cthead 256 at P = 2, 1-degree orbit: the first turn to x moved 15.5 MiB in 17.6 ms
// and encoded 9 ms on its path). Only while the memory limit holds them beside everything else (decided
// on the largest rank): ahead of a turn nothing gives way, and with no room the turn moves them, as
// before. Not on a frame that turned or classified again (it has paid enough), nor for a view that does
// not move. (Frames whose own modules moved take a part too: at P = 2 a 1-degree orbit moves some lines
// of the axis in use on a third of its frames, most of them within a rank, and skipping those left the
// modules ahead unfinished at the turn.) Every rank decides alike: the views, the partitions and every
// rank's layouts are every rank's knowledge; only the encoding is each rank's own.
void Engine::place_modules_ahead(Dataset& d, const Request& r, const ViewFactorization& f, Frame& fr) {
  if (d.replicated() || comm_.is_alone()) return;
  const bool turned = d.last_axis_k != f.axis_k;
  const Mat3 before = d.last_rotation;
  d.last_rotation = r.view.world_from_volume_rotation();
  d.last_axis_k = f.axis_k;
  if (turned || fr.new_classification)
    for (Dataset::AxisModules& m : d.axis_modules) m.stored_ahead = false;  // for another turn, or classes
  if (!settings_.modules_ahead || turned || fr.new_classification || !settings_.leave_out.unchanged_modules) return;
  const TurnAhead turn = turn_ahead(r.view, before, d.header.dims, d.header.spacing, kAheadFrames);
  if (turn.frames == 0 || turn.step_degrees > kAheadLargestStep) return;
  const ViewFactorization g =
      factorize(image_from_voxel(turn.view, d.header.dims, d.header.spacing), d.header.dims, d.header.spacing);
  Dataset::AxisModules& a = d.axis_modules[g.axis_k];
  // Pace: the rest over the frames left, done two frames before the turn when the frames allow (a frame
  // that does not take its part, or the turn foreseen a frame late, still leaves them whole in time).
  const int frames_left = std::max(1, turn.frames - 2);
  AheadPart part;  // the encoding's, in slices, within [1/kAxisParts, 1/kAheadLargestPart] of the module's
  part.slices = std::clamp((g.nk + frames_left - 1) / frames_left, g.nk / kAxisParts + 1, g.nk / kAheadLargestPart + 1);
  // Once stored (decided alike on every rank), the partition and the stores stay as they are until the
  // turn, and only the encoding goes on, on each rank by itself.
  if (!a.stored_ahead) {
    const std::string method = r.method == kAutoMethod ? auto_method(comm_.size(), g.nj) : r.method;
    try {
      a.ahead = make_partition(method, g, partition_options(d, r, g, method));
    } catch (const std::invalid_argument&) {
      return;  // (a grid that does not fit that axis: its frame refuses it)
    }
    a.ahead_view = g;
    if (!move_part_ahead(d, g.axis_k, frames_left, fr, &part)) return;  // no room
  }
  double ms = 0;
  try {  // this rank's alone: a failure here must not leave the others in the frame's next collective
    a.renderer.prepare_part(a.ahead_view, a.ahead, comm_.rank(), module_voxels(d, a.ahead, g.axis_k), d.table,
                            d.table_version, module_options(d, r, fr), part.stored_below, part.slices, &ms);
  } catch (const std::exception&) {
    a.renderer.invalidate();  // the turn encodes them, as without the parts
  }
  fr.stats.encode_rle_ms += ms;
  fr.stats.render_ms += ms;
}

// place_modules_ahead()'s exchange: the next part of `axis`'s modules towards the layouts of its
// `ahead` partition (collective). Sets stored_ahead when the stores hold them already; returns false,
// moving nothing, when the memory limit cannot hold them beside everything else.
bool Engine::move_part_ahead(Dataset& d, int axis, int frames_left, Frame& fr, AheadPart* part) {
  Dataset::AxisModules& a = d.axis_modules[axis];
  const int P = comm_.size(), me = comm_.rank();
  const Partition& ahead = a.ahead;
  const ViewFactorization& h = a.ahead_view;
  const VoxelRegion* region = &d.table.region;
  const StoreBudget budget = store_budget(d, axis);
  std::vector<StoreLayout> want;
  bool covered = true;
  for (int q = 0; q < P; ++q) {
    covered = covered && covers(a.layouts[q], layout_of(ahead.modules[q], ahead, h, 0, region));
    want.push_back(next_layout(a.layouts[q], ahead.modules[q], ahead, h, budget.margin, region));
  }
  a.stored_ahead = covered;
  if (covered) return true;
  // The stores keep what they hold, as a repartition's do, while the limit has room (next_layout alone
  // gives back a grown store's lines outside the margin: a 4-degree orbit of CThead 256 at P = 2 then
  // moved 0.2-0.7 MiB on each of the 11 frames before its turn to z in every pass, the same lines again,
  // and the turn's frame moved them back). Otherwise, or when the grown stores would not fit beside
  // everything else, within the margin as before.
  const std::vector<StoreLayout> within = want;
  const bool grown = budget.room && keep_stored_within(budget, a.layouts, want);
  auto fits = [&](const std::vector<StoreLayout>& w) {  // collective
    const size_t incoming = w[me].voxels() * sizeof(uint32_t) + d.axis_modules[d.last_axis_k].renderer.rle_bytes();
    return comm_.allreduce(usage_with(d, incoming), ReduceOp::max) <= static_cast<int64_t>(settings_.memory_limit_bytes);
  };
  if (!fits(want)) {
    if (!grown || !fits(within)) return false;
    want = within;
  }
  // This frame's part: the slices from the first whose layout changes on some rank, as many as hold the
  // rest's voxels (over every rank) shared over the frames left, within [1/kAxisParts, 1/kAheadLargestPart]
  // of the modules' voxels; slices that do not change come along free.
  int lo = INT_MAX, hi = INT_MIN;
  for (const StoreLayout& w : want)
    if (w.k_begin < w.k_end) lo = std::min(lo, w.k_begin), hi = std::max(hi, w.k_end);
  if (lo >= hi) return true;  // no module stores anything
  std::vector<size_t> changed(size_t(hi - lo), 0);
  size_t total = 0, rest = 0;
  int first = hi;
  for (int k = lo; k < hi; ++k) {
    size_t voxels = 0;
    bool changes = false;
    for (int q = 0; q < P; ++q) {
      voxels += rect_at(want[q], k).voxels();
      changes = changes || !same_rect(rect_at(a.layouts[q], k), rect_at(want[q], k));
    }
    total += voxels;
    if (changes) changed[k - lo] = voxels, rest += voxels, first = std::min(first, k);
  }
  const size_t most = std::clamp(rest / size_t(frames_left), total / kAxisParts + 1, total / kAheadLargestPart + 1);
  int k_end = first;
  for (size_t sum = 0; k_end < hi && (k_end == first || sum + changed[k_end - lo] <= most); ++k_end)
    sum += changed[k_end - lo];
  std::vector<StoreLayout> next;
  for (int q = 0; q < P; ++q) next.push_back(splice_layout(a.layouts[q], want[q], k_end));
  auto t0 = Clock::now();
  fr.stats.bytes_moved +=
      static_cast<int64_t>(move_to_layouts(comm_, d.home, std::move(next), a.layouts, a.store, d.exchange));
  fr.stats.repartition_ms += ms_since(t0);
  a.last_used = clock_;
  a.layout_shares = d.shares_laid_out(ahead.method, axis, P);  // (plan_partition()'s hysteresis)
  part->stored_below = k_end;
  part->slices = std::max(part->slices, k_end - first);
  return true;
}

// Stage 4a (replicated): the encodings the module render reads. The axis in use, if the plan
// stage has not encoded it: the ranks encode it together, each rank 1/P of its slices
// (by work when it is known), swapping the encoded slabs. The two other axes follow a
// part at a time, 1/kAxisParts of an axis' work in each frame that keeps the
// classification, so that the view can turn without a frame waiting for a whole axis.
// A frame with a new classification encodes its own axis only: a TF editor dragging a
// point makes one such frame after another, and encoding all three axes in each
// (cthead 256: 3 x 5 ms at P = 1) paid for two it never used. (Left to a background
// thread, an axis was still missing 45 frames into an orbit on a busy host: a 16 ms
// frame at the switch; at a priority that got it done in time, it slowed the first
// frames by up to 3x.) Every rank makes the same encodings in the same frames, so each
// can tell from its own replica whether this one is collective work (no message to
// agree on it). A rank rendering alone (a batch) never encodes: renders_alone() asked
// for its axis to be ready.
void Engine::encode_replica_axes(Dataset& d, const ViewFactorization& f, Frame& fr) {
  if (!d.replica->encoding(f.axis_k, d.table_version)) {
    auto te = Clock::now();
    // An axis switch before the axis is whole: the rest of it, shared by work when it is known.
    const bool known = d.part_work_version == d.table_version;
    d.replica->encode_together(comm_, f.axis_k, d.encoding_key, known ? &d.part_work[f.axis_k] : nullptr);
    fr.stats.encode_rle_ms += ms_since(te);
    fr.stats.reencoded = 1;
  }
  if (comm_.is_alone()) return;
  const bool turned = d.last_axis_k >= 0 && d.last_axis_k != f.axis_k;  // to another principal axis
  const std::array<int, 2> order = axes_ahead(d, f);  // remembers this collective frame's view too
  // No part on a frame that turns to another axis either: it pays for that axis already (the first
  // cuts on it, records not in cache), and a part on top made the worst frame of the 1-degree orbits'
  // first pass at P = 2 (bench_parallel on 355bd76, cthead 256: the frame at the switch to x, 11.6 ms
  // against a 3.1 ms median, with a y part in it). The part goes to the next frame.
  if (fr.new_classification || turned) return;
  for (int axis : order) {
    if (d.replica->encoding(axis, d.table_version)) continue;
    auto te = Clock::now();
    encode_axis_part(d, f.axis_k, axis);
    fr.stats.encode_rle_ms += ms_since(te);  // not `reencoded`: the frame's own axis was ready, and
    return;                                  // the 1d-balanced speeds (render less this) stay measured
  }
}

// The two other axes, the one the view turns to first ahead: of the two, the one that
// leans most in the view 16 frames on, if it keeps turning as since the last collective
// frame (mrbrain's 1-degree orbit turns to x at 27 degrees while it leans to y more
// before; its x not whole then cost that frame 7 ms at P = 1). The same views, the same
// order on every rank.
std::array<int, 2> Engine::axes_ahead(Dataset& d, const ViewFactorization& f) {
  const Vec3 dir = normalize(f.view_dir_voxel);
  auto lean = [&](int a) {
    const double turn = d.last_axis_k >= 0 ? dir[a] - d.last_view_dir[a] : 0.0;
    return std::abs(dir[a] + 16 * turn);
  };
  int first = (f.axis_k + 1) % 3, second = (f.axis_k + 2) % 3;
  if (lean(second) > lean(first)) std::swap(first, second);
  d.last_view_dir = dir;
  d.last_axis_k = f.axis_k;
  return {first, second};
}

// One part of `axis`'s encoding (1/kAxisParts of its estimated work, estimated from the
// encoding of the axis in use), and at P > 1 the
// cost projections of the part's slices, so that a frame turning to this axis cuts on
// them (plan_partition()) instead of a pass over every stored voxel.
void Engine::encode_axis_part(Dataset& d, int axis_in_use, int axis) {
  // Parts of equal estimated work, not of equal slice counts: CThead's middle x slices
  // took 5 ms of a 32-slice part at P = 1, its outer ones 0.1 ms.
  if (d.part_work_version != d.table_version) {
    d.part_work = slice_work(*d.replica->encoding(axis_in_use, d.table_version), d.header.dims);
    d.part_work_version = d.table_version;
  }
  const std::vector<double>& w = d.part_work[axis];
  double total = 0;
  for (double x : w) total += x;
  const int from = d.replica->encoded_slices(axis, d.table_version);
  int to = from;
  for (double part = 0; to < int(w.size()) && (to == from || part + w[to] <= total / kAxisParts); ++to) part += w[to];
  const bool ready = d.replica->encode_some_together(comm_, axis, d.encoding_key, to - from, &w);
  // The cuts of a frame that turns to this axis (plan_partition()) from projections made part by part.
  if (comm_.size() > 1 && !d.encoding_key.keep_footprint) {
    if (d.axis_cost_version[axis] != d.table_version) d.axis_cost_version[axis] = 0;
    const int done = d.replica->encoded_slices(axis, d.table_version);
    if (from == 0 && axis == d.cost_axis) d.cost_valid = false, d.cost_axis = -1;  // not the cuts' any more
    if (from == 0) d.axis_table[axis].reset();  // the last classification's
    if (from == 0) for (auto& a : d.axis_cost[axis].along) a.clear();  // sized again below
    if (from == 0 || d.axis_cost[axis].along[(axis + 1) % 3].size()) {
      CostProjections& c = d.axis_cost[axis];
      add_cost_projection_slices(*d.replica->encoded_part(axis, d.table_version), d.header.dims,
                                 static_cast<uint16_t>(d.encoding_key.alpha.size()), from, done, &c);
      c.id = 0;  // counts changed
      if (ready) {
        d.axis_cost_version[axis] = d.table_version;
        c.id = new_cost_projections_id();
        // The table a frame turning to this axis cuts on (plan_partition(): replicated, across v),
        // built now, in a frame that keeps its axis, instead of in the turning frame's plan (cthead
        // 256's first switch to x: make_partition 0.7 ms against 0.1 ms with the table kept).
        ViewFactorization g;
        g.axis_k = axis;
        g.axis_i = (axis + 1) % 3;
        g.axis_j = (axis + 2) % 3;
        g.ni = d.header.dims[g.axis_i];
        g.nj = d.header.dims[g.axis_j];
        g.nk = d.header.dims[axis];
        d.axis_table[axis] = shared_column_cost_for(g, CutAxis::v, &c);
      }
    }
  }
}

// Stage 5: the partial images into the final image on rank 0.
void Engine::composite_frame(Dataset& d, const Request& r, const Partition& part, const ViewFactorization& f,
                             Frame& fr) {
  CompositeContext& ctx = d.compositing;
  ctx.comm = &comm_;
  ctx.partition = &part;
  ctx.f = &f;
  ctx.partial = &d.partial;
  ctx.partial_content = d.partial_written.lo.size() == size_t(d.partial.height) ? &d.partial_written : nullptr;
  ctx.width = r.view.width;
  ctx.height = r.view.height;
  ctx.want_rgba8 = encodes_from_rgba8(r.format);
  ctx.background = r.background ? &*r.background : nullptr;
  ctx.projection = Projection{r.blend, &d.table, r.min_opacity};  // composite: nothing to classify
  // A merge strategy takes this rank's figures to rank 0 in the message of its pixels (reply():
  // no gather of its own, so rank 0 never waits for a rank that has sent everything).
  // One pointer captured: std::function keeps it in place (three pointers would be a heap block a frame).
  struct Carry {
    Engine* engine;
    const Dataset* d;
    const Frame* fr;
  } carry{this, &d, &fr};
  ctx.append_carry = [k = &carry](const CompositeContext& c, std::vector<uint8_t>& out) {
    RankFrameStats s = k->fr->stats;
    s.warp_ms = c.warp_ms;
    s.composite_ms = c.composite_ms;
    s.bytes_sent = static_cast<int64_t>(k->engine->comm_.bytes_sent() - k->fr->bytes_before + out.size());  // with its pixels
    k->engine->finish_stats(*k->d, k->fr->faults_before, s);
    const size_t at = out.size();
    out.resize(at + sizeof s);
    std::memcpy(out.data() + at, &s, sizeof s);
  };
  struct CarryOff {  // the carry refers to this frame: it never outlives the call
    CompositeContext& c;
    ~CarryOff() { c.append_carry = nullptr; }
  } carry_off{ctx};
  try {
    composite(r.compositing, ctx);
  } catch (const std::invalid_argument& e) {  // a strategy that cannot combine this partition
    throw ProtocolError("invalid_request", "compositing", std::string("compositing: ") + e.what());
  }
  fr.stats.warp_ms = ctx.warp_ms;
  fr.stats.composite_ms = ctx.composite_ms;
}

std::vector<double> next_strip_shares(std::vector<double> shares, const std::vector<double>& speed,
                                      const std::vector<double>& fixed_ms, double cost) {
  // Equal ends T with sum x_q = C: x_q = speed[q] (T - fixed[q]), T = (C + sum speed[q] fixed[q]) / sum speed[q]
  // over the ranks that start before T (a rank whose fixed time is past T takes nothing; T again without it).
  const size_t P = shares.size();
  std::vector<bool> in(P, true);
  double end = 0;
  for (bool again = true; again;) {
    double total = 0, weighted = 0;
    for (size_t q = 0; q < P; ++q)
      if (in[q]) total += speed[q], weighted += speed[q] * fixed_ms[q];
    end = (cost + weighted) / total;
    again = false;
    for (size_t q = 0; q < P; ++q)
      if (in[q] && fixed_ms[q] >= end) in[q] = false, again = true;
  }
  double sum = 0;
  for (size_t q = 0; q < P; ++q) {
    const double target = in[q] ? speed[q] * (end - fixed_ms[q]) / cost : 0.0;
    sum += (shares[q] = std::clamp(0.5 * shares[q] + 0.5 * target, 0.05 / double(P), 1.0));
  }
  for (double& s : shares) s /= sum;
  return shares;
}

// After a 1d-balanced frame: the next frame's strip shares. Equal non-transparent
// voxel counts are not equal times (early termination and the opaque-pixel skip
// make a strip's cost depend on what is in front; measured on CThead at P = 2:
// 1.35 ms against 0.68 ms). Each rank's speed is its module's cost over its
// compositing and warp time (both scale with its strip: a cut balanced on the
// render alone left one rank a third more warp, measured on CThead 512 at P = 2);
// the shares move halfway towards the speed shares each frame. Rank 0 decides
// and broadcasts (it does not wait for the others to receive), so every rank
// cuts the same strips.
void Engine::rebalance_strips(Dataset& d, const Partition& part, int axis_k) {
  const int P = comm_.size();
  if (P == 1 || part.method != "1d-balanced") return;
  std::vector<double>& axis_shares = d.strip_shares[axis_k];
  std::vector<uint8_t> wire;
  if (comm_.rank() == 0) {
    std::vector<double> shares = axis_shares.size() == size_t(P) ? axis_shares : std::vector<double>(P, 1.0 / P);
    std::vector<double> speed(P, 0), fixed(P, 0);
    bool measured = true;
    double slowest = 0, mean = 0;  // compositing times
    for (int q = 0; q < P; ++q) {
      const RankFrameStats& s = d.all_stats[q];
      const double ms = s.render_ms - s.encode_rle_ms + s.warp_ms;
      const int64_t cost = part.modules[q].nontransparent_count;
      // What rank q spends before its strip's work, which its strip's size does not change: how
      // long after rank 0 it started (one host, one steady clock), its classification and plan, and
      // replicated its encoding (distributed, a frame's moves and encodings are that frame's, and
      // `encoded` below leaves the heavy ones unmeasured). Shares that equal the strips' times alone
      // left rank 0 waiting for the last rank's pixels by that much (cthead 256 1-degree orbit at
      // P = 2: 0.4 ms of a 2.6 ms frame in rank 0's composite, with render + warp 1.59 against 1.60 ms).
      const bool one_clock = std::memcmp(s.host.data(), d.all_stats[0].host.data(), s.host.size()) == 0;
      const double lag = one_clock ? std::max(0.0, s.started_ms - d.all_stats[0].started_ms) : 0.0;
      fixed[q] = lag + s.classify_ms + s.plan_ms + (d.replicated() ? s.repartition_ms + s.encode_rle_ms : 0.0);
      // Distributed, most frames that repartition encode a few lines: their render less the
      // encoding is still a measure (else the shares stopped moving: 1.3 M against 6.1 M voxels,
      // 1.6 against 7.8 ms, over 60 frames of CThead 256's 1-degree orbit at P = 2).
      const bool encoded = s.reencoded && (d.replicated() || s.encode_rle_ms > 0.3 * s.render_ms);
      measured = measured && !encoded && ms > 0.05 && cost > 0;
      speed[q] = measured ? double(cost) / ms : 0;
      slowest = std::max(slowest, ms);
      mean += ms / P;
    }
    // Two measured frames in a row: on a loaded host one frame's times swing by 5x (the
    // scheduler's, not the cuts'), and following each swing moved voxels on most static frames.
    d.imbalanced_frames = measured && slowest > kUrgentImbalance * mean ? d.imbalanced_frames + 1 : 0;
    const bool urgent = d.imbalanced_frames >= 2;
    // Distributed, the shares follow every measured frame, as replicated: moving a cut moves voxels, but
    // plan_partition() cuts on new shares only where the stores hold what their modules need (or the
    // imbalance is urgent), and otherwise keeps the cuts the stores were laid out for. (Shares that
    // moved only when the ranks' times differed by more than a tenth left rank 0 waiting for the other
    // rank's pixels: pool_ab, 4-degree orbits at P = 2, rank 0's composite stage 0.19-0.32 ms against
    // 0.05 following every frame, the median frame 3-5% shorter, the MiB moved the same.)
    if (measured) {
      double cost = 0;
      for (int q = 0; q < P; ++q) cost += double(part.modules[q].nontransparent_count);
      shares = next_strip_shares(std::move(shares), speed, fixed, cost);
    }
    shares.push_back(urgent ? 1.0 : 0.0);  // sent with the shares: every rank keeps or moves the same cuts
    wire.resize((P + 1) * sizeof(double));
    std::memcpy(wire.data(), shares.data(), wire.size());
  }
  comm_.broadcast(wire, 0);
  axis_shares.resize(P + 1);
  std::memcpy(axis_shares.data(), wire.data(), wire.size());
  d.urgent_rebalance = axis_shares[P] != 0.0;
  axis_shares.resize(P);
}

// Stage 6: every rank's figures to rank 0 (with the pixels, or a gather), which encodes the image and
// builds the header.
void Engine::finish_stats(const Dataset& d, int64_t faults_before, RankFrameStats& s) const {
  s.page_faults = static_cast<int32_t>(std::clamp<int64_t>(thread_minor_faults() - faults_before, 0, INT32_MAX));
  s.resident_bytes = static_cast<int64_t>(d.bytes());
  s.planning_bytes = static_cast<int64_t>(d.planning_bytes());
  if (d.replica)
    for (int a = 0; a < 3; ++a) s.axes_ready |= d.replica->encoding(a, d.table_version) ? 1 << a : 0;
}

Reply Engine::reply(Dataset& d, const Request& r, const Partition& part, const ViewFactorization& f, Frame& fr) {
  finish_stats(d, fr.faults_before, fr.stats);
  const int P = comm_.size();
  CompositeContext& ctx = d.compositing;
  if (ctx.carry_delivered) {  // the other ranks' figures came with their pixels
    if (comm_.rank() == 0) {
      d.all_stats.resize(P);
      d.all_stats[0] = fr.stats;
      for (int q = 1; q < P; ++q) {
        if (ctx.carried[q].size() != sizeof(RankFrameStats)) throw std::runtime_error("reply: malformed rank figures");
        std::memcpy(static_cast<void*>(&d.all_stats[q]), ctx.carried[q].data(), sizeof(RankFrameStats));
      }
    }
  } else {
    std::vector<uint8_t> all;
    std::vector<size_t> counts;
    comm_.gatherv(&fr.stats, sizeof fr.stats, 0, all, counts);
    if (comm_.rank() == 0) {
      d.all_stats.resize(P);
      std::memcpy(static_cast<void*>(d.all_stats.data()), all.data(), all.size());
    }
  }
  Reply out;
  rebalance_strips(d, part, f.axis_k);
  if (comm_.rank() != 0) return out;
  auto t_enc = Clock::now();
  if (ctx.rgba8_ready) {  // the ranks converted their own pixels (background included)
    out.payload = encode_rgba8(std::move(ctx.rgba8), r.view.width, r.view.height, r.format, r.jpeg_quality);
  } else {
    const Image* img = &ctx.image;
    if (r.background) {  // on a copy: the compositor keeps its image's buffers for the next frame
      d.final_image = ctx.image;
      composite_over_background(d.final_image, *r.background);
      img = &d.final_image;
    }
    out.payload = encode_image(*img, r.format, r.jpeg_quality);
  }
  FrameSummary s;
  s.method = fr.method;
  s.encode_ms = ms_since(t_enc);
  s.residency = d.replicated() ? "replicated" : "distributed";
  s.total_ms = ms_since(fr.started);
  out.header = render_reply(r, part, f, d.all_stats, s);
  return out;
}

}  // namespace sw
