// partition.cpp: names of the partition enums, final-pixel ownership shared by every method.
#include <cmath>

#include "partition/methods.h"

namespace sw {

const char* cut_axis_name(CutAxis a) { return a == CutAxis::u ? "u" : "v"; }

const char* compositing_name(Compositing c) {
  switch (c) {
    case Compositing::merge: return "merge";
    case Compositing::over: return "over";
    case Compositing::binary_swap: return "binary_swap";
    case Compositing::over_then_merge: return "over_then_merge";
  }
  return "?";
}

const char* partition_case_name(PartitionCase c) {
  switch (c) {
    case PartitionCase::none: return "none";
    case PartitionCase::steep: return "case1";
    case PartitionCase::exact: return "case2";
    case PartitionCase::shallow: return "case3";
  }
  return "?";
}

void add_merge_strips(Partition& part, const CutFrame& fr, const ColumnCost& cost, const std::vector<int>& cuts) {
  for (size_t p = 0; p + 1 < cuts.size(); ++p) {
    Module m = strip_module(fr, cost, Range{cuts[p], cuts[p + 1]}, Range{0, fr.nk});
    m.rank = static_cast<int>(p);
    m.col = static_cast<int>(p);
    part.modules.push_back(std::move(m));
  }
  std::vector<Module*> strips;
  for (Module& m : part.modules) strips.push_back(&m);
  assign_strip_ownership(strips);
}

void assign_strip_ownership(const std::vector<Module*>& strips) {
  std::vector<Range> r;
  std::vector<bool> active;
  for (const Module* m : strips) {
    r.push_back(m->strip);
    active.push_back(!m->empty);
  }
  std::vector<Range> fin = final_ranges(r, active);
  for (size_t s = 0; s < strips.size(); ++s) {
    strips[s]->final_lo = fin[s].lo;
    strips[s]->final_hi = fin[s].hi;
    strips[s]->owns_final = fin[s].hi > fin[s].lo;
  }
}

void assign_tiles(Partition& p) {
  std::vector<Module*> busy;  // non-empty modules, rank order
  for (Module& m : p.modules) {
    m.strip = Range{};
    m.final_lo = m.final_hi = 0;
    m.owns_final = false;
    if (!m.empty) busy.push_back(&m);
  }
  if (busy.empty() && !p.modules.empty()) busy.push_back(&p.modules[0]);
  std::vector<int> b = equal_width_cuts(p.extent, static_cast<int>(busy.size()));
  for (size_t t = 0; t < busy.size(); ++t) busy[t]->strip = Range{b[t], b[t + 1]};
  std::vector<Range> strips;
  std::vector<bool> active;
  for (Module* m : busy) {
    strips.push_back(m->strip);
    active.push_back(true);
  }
  std::vector<Range> fin = final_ranges(strips, active);
  for (size_t t = 0; t < busy.size(); ++t) {
    busy[t]->final_lo = fin[t].lo;
    busy[t]->final_hi = fin[t].hi;
    busy[t]->owns_final = fin[t].hi > fin[t].lo;
  }
}

int final_owner(const Partition& p, const ViewFactorization& f, int c, int r) {
  // The warp's formula (render/warp.h intermediate_coords): centre of the pixel, inverse warp.
  double u, v;
  f.image_from_intermediate.inverse().apply(c + 0.5, r + 0.5, &u, &v);
  double q = std::floor(p.cut_axis == CutAxis::u ? u : v);
  for (const Module& m : p.modules) {
    if (!m.owns_final) continue;
    bool above_lo = m.final_lo == INT_MIN || q >= m.final_lo;
    bool below_hi = m.final_hi == INT_MAX || q < m.final_hi;
    if (above_lo && below_hi) return m.rank;
  }
  return -1;
}

}  // namespace sw
