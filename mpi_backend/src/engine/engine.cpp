// engine.cpp: data set residency, partition changes, the per-frame render and the reply.
#include "engine/engine.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>

#include "composite/compositor.h"
#include "distribution/home_slab.h"
#include "partition/column_cost.h"
#include "render/classification.h"
#include "render/image_io.h"
#include "render/module_render.h"
#include "view/factorization.h"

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

}  // namespace

// Voxel lines stored beyond a module's needs on each side (see render()).
constexpr int kStoreMargin = 12;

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
  ClassQuantizer quantizer;               // scalar -> class (global value range)
  HomeSlab home;                          // this rank's z-slab: classes + normals
  ModuleStore store;                      // this rank's current module voxels
  std::vector<StoreLayout> layouts;       // every rank's current module layout
  // Classification state.
  std::string classification_key;         // TF + shading + min opacity it was built for
  ClassificationTable table;              // classes -> opacity, colour
  CostProjections cost;                   // non-transparent projections (for balanced cuts)
  bool cost_valid = false;                // cost matches classification_key
  ModuleRenderer renderer;                // this rank's module RLE, reused while nothing changed
  uint64_t table_version = 0;             // bumped with every classification change
  FrameTables frame;                      // per-view tables (buffers reused)
  IntermediateImage partial;              // this rank's partial intermediate image (buffers reused)
  CompositeContext compositing;           // compositor inputs, outputs and scratch (buffers reused)
  uint64_t last_used = 0;                 // LRU clock
  double load_ms = 0;                     // time the load took
  size_t bytes() const { return home.bytes() + store.bytes() + renderer.rle_bytes(); }
};

Engine::Engine(Communicator& comm, EngineSettings settings)
    : comm_(comm), settings_(std::move(settings)), started_at_(now_s()) {}
Engine::~Engine() = default;
int Engine::rank() const { return comm_.rank(); }
int Engine::ranks() const { return comm_.size(); }

Engine::Dataset& Engine::resident(const std::string& name) {
  auto it = datasets_.find(name);
  if (it != datasets_.end()) {
    it->second->last_used = ++clock_;
    return *it->second;
  }
  auto t0 = Clock::now();
  auto ds = std::make_unique<Dataset>();
  ds->name = name;
  const int P = comm_.size(), me = comm_.rank();
  std::string raw_path;
  size_t offset = 0;
  Volume values;
  SlabRange range;
  int za = 0;
  collectively(comm_, "bad_dataset", [&] {
    std::string path = settings_.catalog.resolve(name);
    ds->info = read_volume_info(path);
    // Rank 0 decompresses a gzip payload once; the others wait, then seek into it.
    if (me == 0) raw_path = raw_payload_path(ds->info, settings_.cache_dir, &offset);
  });
  collectively(comm_, "bad_dataset", [&] {
    if (me != 0) raw_path = raw_payload_path(ds->info, settings_.cache_dir, &offset);
    const int nz = ds->info.dims[2];
    range = home_slab(nz, P, me);
    za = std::max(0, range.z_begin - 1);
    const int zb = std::min(nz, range.z_end + 1);
    if (range.size() > 0) values = read_slab(ds->info, raw_path, offset, za, zb);  // own slab + halo only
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
  ds->header.name = name;
  ds->quantizer = make_quantizer(ds->header);
  if (range.size() > 0) ds->home = classify_slab(values, za, ds->info.dims, range, ds->quantizer);
  else {
    ds->home.range = range;
    ds->home.dims = ds->info.dims;
  }
  ds->layouts.assign(P, StoreLayout{});
  ds->load_ms = ms_since(t0);
  ds->last_used = ++clock_;
  Dataset& ref = *ds;
  datasets_[name] = std::move(ds);
  evict_over_limit(name);
  return ref;
}

void Engine::evict_over_limit(const std::string& keep) {
  // Decided on the largest rank's usage, so every rank evicts the same sets.
  while (datasets_.size() > 1) {
    int64_t mine = 0;
    for (const auto& [n, d] : datasets_) mine += static_cast<int64_t>(d->bytes());
    if (comm_.allreduce(mine, ReduceOp::max) <= static_cast<int64_t>(settings_.memory_limit_bytes)) return;
    auto lru = datasets_.end();
    for (auto it = datasets_.begin(); it != datasets_.end(); ++it)
      if (it->first != keep && (lru == datasets_.end() || it->second->last_used < lru->second->last_used)) lru = it;
    if (lru == datasets_.end()) return;
    datasets_.erase(lru);
  }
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

Reply Engine::status(const Request& r) {
  Reply out;
  out.header = ok_reply(r.id, r.type);
  out.header["ranks"] = comm_.size();
  nlohmann::json list = nlohmann::json::array();
  for (const auto& [name, d] : datasets_) {
    int64_t bytes = comm_.allreduce(static_cast<int64_t>(d->bytes()), ReduceOp::sum);
    list.push_back({{"name", name}, {"dims", d->header.dims}, {"bytes", bytes}, {"load_ms", d->load_ms}});
  }
  out.header["datasets"] = list;
  out.header["requests_served"] = clock_;
  out.header["uptime_s"] = now_s() - started_at_;
  out.header["memory_limit_bytes"] = settings_.memory_limit_bytes;
  return out;
}

Reply Engine::render(const Request& r) {
  auto t_start = Clock::now();
  Dataset& d = resident(r.dataset);
  const int P = comm_.size(), me = comm_.rank();
  const uint64_t bytes_before = comm_.bytes_sent();

  // Classification: re-built only when the TF, shading or threshold changed.
  const bool shaded = r.shading.value_or(r.tf.shading.enabled);
  std::string key = transfer_function_to_json(r.tf).dump() + (shaded ? "|s" : "|u") + std::to_string(r.min_opacity);
  if (key != d.classification_key) {
    d.table = build_classification_table(r.tf, d.header, d.quantizer, shaded);
    d.classification_key = key;
    d.cost_valid = false;
    ++d.table_version;
  }

  const ViewFactorization f = factorize(image_from_voxel(r.view, d.header.dims, d.header.spacing), d.header.dims,
                                        d.header.spacing);
  PartitionOptions popt;
  popt.ranks = P;
  popt.grid = r.grid;
  std::string method = r.method;
  if (method == "auto") method = auto_method(P, f.nj);
  if (method.find("balanced") != std::string::npos) {
    if (!d.cost_valid) {
      // Projections of the non-transparent mask: each rank sums its own slab, then all add up.
      std::vector<uint8_t> mask(d.home.classes.size());
      for (size_t n = 0; n < mask.size(); ++n) mask[n] = d.table.alpha[d.home.classes[n]] > r.min_opacity;
      std::array<int, 3> slab_dims{d.header.dims[0], d.header.dims[1], d.home.range.size()};
      CostProjections local = cost_projections(mask, slab_dims);
      d.cost = CostProjections{};
      d.cost.dims = d.header.dims;
      const int nx = d.header.dims[0], ny = d.header.dims[1], nz = d.header.dims[2];
      d.cost.along[0].assign(size_t(nz) * ny, 0);
      d.cost.along[1].assign(size_t(nz) * nx, 0);
      d.cost.along[2] = local.along[2];
      d.cost.along[2].resize(size_t(ny) * nx, 0);
      const int z0 = d.home.range.z_begin;
      for (int z = 0; z < d.home.range.size(); ++z) {
        std::copy_n(local.along[0].begin() + size_t(z) * ny, ny, d.cost.along[0].begin() + size_t(z + z0) * ny);
        std::copy_n(local.along[1].begin() + size_t(z) * nx, nx, d.cost.along[1].begin() + size_t(z + z0) * nx);
      }
      for (auto& a : d.cost.along) comm_.allreduce(a.data(), static_cast<int>(a.size()), ReduceOp::sum);
      d.cost.total = comm_.allreduce(local.total, ReduceOp::sum);
      d.cost_valid = true;
    }
    popt.cost = &d.cost;
  }
  Partition part;
  try {
    part = make_partition(method, f, popt);
  } catch (const std::invalid_argument& e) {
    throw ProtocolError("invalid_request", r.grid ? "grid" : "method", e.what());
  }

  // Repartition only when some rank's module needs a voxel it does not
  // store; then store the new modules widened by a margin (hysteresis: an
  // orbit's small steps then move nothing) and move only what changed.
  auto t_rep = Clock::now();
  bool changed = false;
  for (int q = 0; q < P && !changed; ++q) changed = !covers(d.layouts[q], layout_of(part.modules[q], part, f));
  std::vector<StoreLayout> next;
  if (changed) {
    next.reserve(P);
    for (const Module& m : part.modules) next.push_back(layout_of(m, part, f, kStoreMargin));
  }
  uint64_t moved_local = 0;
  if (changed) {
    std::vector<std::vector<uint32_t>> out(P);
    std::vector<size_t> send_counts(P, 0);
    for (int q = 0; q < P; ++q) {
      if (q == me) continue;
      pack_for_rank(d.home, next[q], d.layouts[q], &out[q]);
      send_counts[q] = out[q].size() * sizeof(uint32_t);
    }
    std::vector<uint8_t> send_buf;
    for (int q = 0; q < P; ++q)
      send_buf.insert(send_buf.end(), reinterpret_cast<const uint8_t*>(out[q].data()),
                      reinterpret_cast<const uint8_t*>(out[q].data()) + send_counts[q]);
    std::vector<uint8_t> recv_buf;
    std::vector<size_t> recv_counts;
    comm_.alltoallv(send_buf.data(), send_counts, recv_buf, recv_counts);
    std::vector<std::vector<uint32_t>> received(P);
    size_t at = 0;
    for (int q = 0; q < P; ++q) {
      received[q].resize(recv_counts[q] / sizeof(uint32_t));
      if (recv_counts[q]) std::memcpy(received[q].data(), recv_buf.data() + at, recv_counts[q]);
      at += recv_counts[q];
    }
    for (size_t c : send_counts) moved_local += c;
    d.store = assemble_store(next[me], d.home, d.store, P, received);
    d.layouts = std::move(next);
    // The module renderer's encoding stays valid: a voxel's class and normal do not
    // depend on which store holds it, and it re-encodes by itself when the module
    // needs lines its encoding lacks.
  }
  const double repartition_ms = ms_since(t_rep);

  // Render this rank's module, then composite.
  ModuleVoxels voxels;
  voxels.dims = d.header.dims;
  voxels.line_source = d.store.line_source();
  ModuleRenderOptions mopt;
  mopt.ert_threshold = r.ert;
  mopt.min_opacity = r.min_opacity;
  mopt.shading = shaded;
  mopt.halo_margin = kStoreMargin;  // encode what is stored, so the encoding survives the same small steps
  auto t_render = Clock::now();
  build_frame_tables(d.table, f.sample_length, r.view.world_from_volume_rotation(), &d.frame);
  ModuleRenderStats mst;
  d.renderer.render(f, part, me, voxels, d.table, d.table_version, d.frame, mopt, d.partial, &mst);
  const double render_ms = ms_since(t_render);
  const uint64_t composited_local = mst.voxels_composited;

  CompositeContext& ctx = d.compositing;
  ctx.comm = &comm_;
  ctx.partition = &part;
  ctx.f = &f;
  ctx.partial = &d.partial;
  ctx.width = r.view.width;
  ctx.height = r.view.height;
  try {
    composite(r.compositing, ctx);
  } catch (const std::invalid_argument& e) {  // a strategy that cannot combine this partition
    throw ProtocolError("invalid_request", "compositing", std::string("compositing: ") + e.what());
  }

  // Per-rank figures to rank 0.
  const uint64_t sent = comm_.bytes_sent() - bytes_before;
  double mine[8] = {render_ms, ctx.warp_ms, ctx.composite_ms, repartition_ms,
                    double(part.modules[me].voxel_count), double(composited_local), double(sent),
                    double(moved_local)};
  std::vector<uint8_t> all;
  std::vector<size_t> counts;
  comm_.gatherv(mine, sizeof mine, 0, all, counts);
  int64_t moved_total = comm_.allreduce(static_cast<int64_t>(moved_local), ReduceOp::sum);

  Reply out;
  if (me != 0) return out;
  Image img = ctx.image;  // copy: ctx keeps its buffers for the next frame
  if (r.background) composite_over_background(img, *r.background);
  auto t_enc = Clock::now();
  out.payload = encode_image(img, r.format, r.jpeg_quality);
  const double encode_ms = ms_since(t_enc);

  nlohmann::json ranks = nlohmann::json::array();
  double max_render = 0, max_warp = 0, max_comp = 0, max_rep = 0;
  uint64_t composited = 0;
  for (int q = 0; q < P; ++q) {
    const double* v = reinterpret_cast<const double*>(all.data()) + 8 * q;
    ranks.push_back({{"rank", q}, {"render_ms", v[0]}, {"warp_ms", v[1]}, {"composite_ms", v[2]},
                     {"repartition_ms", v[3]}, {"voxels", int64_t(v[4])}, {"voxels_composited", int64_t(v[5])},
                     {"bytes_sent", int64_t(v[6])}});
    max_render = std::max(max_render, v[0]);
    max_warp = std::max(max_warp, v[1]);
    max_comp = std::max(max_comp, v[2]);
    max_rep = std::max(max_rep, v[3]);
    composited += uint64_t(v[5]);
  }
  out.header = ok_reply(r.id, r.type);
  out.header["width"] = r.view.width;
  out.header["height"] = r.view.height;
  out.header["format"] = format_wire_name(r.format);
  out.header["content_type"] = mime_type(r.format);
  out.header["partition"] = {{"method", method},
                             {"case", part.pcase == PartitionCase::none ? nlohmann::json(nullptr)
                                                                        : nlohmann::json(int(part.pcase))},
                             {"tan_theta", part.tan_theta},
                             {"grid", {part.grid.rows, part.grid.cols}},
                             {"cut_axis", cut_axis_name(part.cut_axis)},
                             {"principal_axis", std::string(1, "xyz"[f.axis_k])}};
  out.header["compositing"] = r.compositing;
  out.header["repartitioned"] = changed;
  out.header["bytes_moved"] = moved_total;
  out.header["voxels_composited"] = composited;
  out.header["timings_ms"] = {{"repartition", max_rep}, {"render", max_render}, {"warp", max_warp},
                              {"composite", max_comp}, {"encode", encode_ms}, {"total", ms_since(t_start)}};
  out.header["ranks"] = ranks;
  return out;
}

}  // namespace sw
