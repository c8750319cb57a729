// partition_json.cpp: JSON form of a partition and of its metrics.
#include "partition/partition_json.h"

namespace sw {

namespace {

nlohmann::json range_json(Range r) { return nlohmann::json::array({r.lo, r.hi}); }

nlohmann::json bound_json(int x) { return (x == INT_MIN || x == INT_MAX) ? nlohmann::json(nullptr) : nlohmann::json(x); }

}  // namespace

nlohmann::json partition_to_json(const Partition& p, bool per_slice) {
  nlohmann::json j;
  j["method"] = p.method;
  j["case"] = partition_case_name(p.pcase);
  j["tan_theta"] = p.tan_theta;
  j["cut_axis"] = cut_axis_name(p.cut_axis);
  j["grid"] = {p.grid.rows, p.grid.cols};
  j["compositing"] = compositing_name(p.compositing);
  j["n_cut"] = p.n_cut;
  j["n_other"] = p.n_other;
  j["nk"] = p.nk;
  j["extent"] = p.extent;
  j["other_extent"] = p.other_extent;
  nlohmann::json mods = nlohmann::json::array();
  for (const Module& m : p.modules) {
    nlohmann::json o;
    o["rank"] = m.rank;
    o["row"] = m.row;
    o["col"] = m.col;
    o["slices"] = range_json(m.slices);
    o["region_u"] = range_json(m.region_u);
    o["region_v"] = range_json(m.region_v);
    o["strip"] = range_json(m.strip);
    o["final"] = m.owns_final ? nlohmann::json::array({bound_json(m.final_lo), bound_json(m.final_hi)})
                              : nlohmann::json(nullptr);
    o["warp_range"] = {bound_json(m.final_lo), bound_json(m.final_hi)};
    o["owns_final"] = m.owns_final;
    o["voxels"] = m.voxel_count;
    o["nontransparent"] = m.nontransparent_count;
    o["empty"] = m.empty;
    o["front_to_back"] = m.front_to_back_order;
    if (per_slice) {
      nlohmann::json need = nlohmann::json::array(), own = nlohmann::json::array();
      for (size_t s = 0; s < m.needed.size(); ++s) {
        need.push_back(range_json(m.needed[s]));
        own.push_back(range_json(m.owned[s]));
      }
      o["needed"] = std::move(need);
      o["owned"] = std::move(own);
    }
    mods.push_back(std::move(o));
  }
  j["modules"] = std::move(mods);
  return j;
}

nlohmann::json metrics_to_json(const PartitionMetrics& m) {
  return {{"ranks", m.ranks},
          {"empty_modules", m.empty_modules},
          {"max_voxels", m.max_voxels},
          {"mean_voxels", m.mean_voxels},
          {"voxel_imbalance", m.voxel_imbalance()},
          {"max_nontransparent", m.max_nontransparent},
          {"mean_nontransparent", m.mean_nontransparent},
          {"nontransparent_imbalance", m.nontransparent_imbalance()},
          {"overlap_pixels", m.overlap_pixels},
          {"exchange_bytes", m.exchange_bytes},
          {"gather_bytes", m.gather_bytes},
          {"bytes", m.bytes()},
          {"final_pixels", m.final_pixels}};
}

}  // namespace sw
