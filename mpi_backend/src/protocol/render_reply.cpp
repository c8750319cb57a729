// render_reply.cpp: assembling the render reply header.
#include "protocol/render_reply.h"

#include <algorithm>

#include <sys/resource.h>
#include <unistd.h>

namespace sw {

const HostName& this_host_name() {
  static const HostName name = [] {
    HostName n{};
    if (::gethostname(n.data(), n.size() - 1) != 0) n = {};
    n.back() = 0;  // gethostname need not terminate a truncated name
    return n;
  }();
  return name;
}

int64_t thread_minor_faults() {
#ifdef RUSAGE_THREAD
  rusage u{};
  if (::getrusage(RUSAGE_THREAD, &u) == 0) return u.ru_minflt;
#endif
  return 0;
}

nlohmann::json render_reply(const Request& r, const Partition& part, const ViewFactorization& f,
                            const std::vector<RankFrameStats>& ranks, const FrameSummary& frame) {
  nlohmann::json per_rank = nlohmann::json::array();
  RankFrameStats worst;  // per-stage maxima: the stage lasts as long as its slowest rank
  int64_t composited = 0, moved = 0;
  bool repartitioned = false;
  for (size_t q = 0; q < ranks.size(); ++q) {
    const RankFrameStats& s = ranks[q];
    // How long after rank 0 this rank joined (woken, scheduled): rank 0 waits for it in the
    // first collective. Meaningful when the ranks share a host (one steady clock).
    const double lag = s.started_ms - ranks[0].started_ms;
    worst.started_ms = std::max(worst.started_ms, lag);
    per_rank.push_back({{"rank", q}, {"host", std::string(s.host.data())}, {"start_lag_ms", lag}, {"classify_ms", s.classify_ms}, {"plan_ms", s.plan_ms}, {"render_ms", s.render_ms}, {"encode_rle_ms", s.encode_rle_ms},
                        {"warp_ms", s.warp_ms}, {"composite_ms", s.composite_ms},
                        {"repartition_ms", s.repartition_ms}, {"voxels", s.voxels},
                        {"voxels_composited", s.voxels_composited}, {"bytes_sent", s.bytes_sent},
                        {"bytes_moved", s.bytes_moved}, {"resident_bytes", s.resident_bytes},
                        {"planning_bytes", s.planning_bytes}, {"page_faults", s.page_faults},
                        {"axes_ready", std::string(s.axes_ready & 1 ? "x" : "") + (s.axes_ready & 2 ? "y" : "") +
                                           (s.axes_ready & 4 ? "z" : "")}});
    worst.classify_ms = std::max(worst.classify_ms, s.classify_ms);
    worst.plan_ms = std::max(worst.plan_ms, s.plan_ms);
    worst.render_ms = std::max(worst.render_ms, s.render_ms);
    worst.warp_ms = std::max(worst.warp_ms, s.warp_ms);
    worst.composite_ms = std::max(worst.composite_ms, s.composite_ms);
    worst.repartition_ms = std::max(worst.repartition_ms, s.repartition_ms);
    composited += s.voxels_composited;
    moved += s.bytes_moved;
    repartitioned = repartitioned || s.repartitioned;
  }
  nlohmann::json h = ok_reply(r.id, r.type);
  h["width"] = r.view.width;
  h["height"] = r.view.height;
  h["format"] = format_wire_name(r.format);
  h["content_type"] = mime_type(r.format);
  h["partition"] = {{"method", frame.method},
                    {"case", part.pcase == PartitionCase::none ? nlohmann::json(nullptr) : nlohmann::json(int(part.pcase))},
                    {"tan_theta", part.tan_theta},
                    {"grid", {part.grid.rows, part.grid.cols}},
                    {"cut_axis", cut_axis_name(part.cut_axis)},
                    {"principal_axis", std::string(1, "xyz"[f.axis_k])}};
  h["compositing"] = r.compositing;
  h["residency"] = frame.residency;
  h["repartitioned"] = repartitioned;
  h["bytes_moved"] = moved;
  h["voxels_composited"] = composited;
  h["timings_ms"] = {{"start_lag", worst.started_ms}, {"classify", worst.classify_ms}, {"plan", worst.plan_ms}, {"repartition", worst.repartition_ms}, {"render", worst.render_ms}, {"warp", worst.warp_ms},
                     {"composite", worst.composite_ms}, {"encode", frame.encode_ms}, {"total", frame.total_ms}};
  h["ranks"] = per_rank;
  return h;
}

}  // namespace sw
