// select.cpp: the one place that switches on the compositing strategy: names, validity, automatic's policy.
#include <stdexcept>

#include "composite/strategies.h"

namespace sw {

namespace {

struct StrategyEntry {
  const char* name;  // name on the command line and the wire
  CompositeFn run;   // the strategy
};

// The strategy registry, in the wire schema's order: automatic (the default) first.
const StrategyEntry kStrategies[] = {
    {"automatic", composite_automatic},
    {"merge_gatherv", composite_merge_gatherv},
    {"over_gather", composite_over_gather},
    {"binary_swap", composite_binary_swap},
    {"column_over_merge", composite_column_over_merge},
    {"column_warp_over", composite_column_warp_over},
};

std::string strategy_list() {
  std::string s;  // "automatic, merge_gatherv, ..."
  for (const StrategyEntry& e : kStrategies) s += (s.empty() ? "" : ", ") + std::string(e.name);
  return s;
}

}  // namespace

bool composite_strategy_exact(const std::string& name) { return name != "column_warp_over"; }

std::vector<std::string> composite_strategy_names() {
  std::vector<std::string> names;
  for (const StrategyEntry& e : kStrategies) names.push_back(e.name);
  return names;
}

CompositeStrategy CompositeStrategy::create(const std::string& name) {
  for (const StrategyEntry& e : kStrategies)
    if (name == e.name) return CompositeStrategy{e.name, e.run};
  throw std::invalid_argument("unknown compositing strategy \"" + name + "\" (valid strategies: " + strategy_list() +
                              ")");
}

// Which partitions each strategy reproduces:
//   merge_gatherv      disjoint strips only (merge);
//   over_gather        any partition whose front_to_back_order is one order along every ray (over, binary_swap);
//   binary_swap        the same;
//   column_over_merge  grid columns (over_then_merge) and merge strips (columns of one slab);
//   column_warp_over   grid columns (over_then_merge) in the paper's order; not exact (its error is measured);
//   automatic          every kind.
bool CompositeStrategy::supports(Compositing c) const {
  if (run == composite_automatic) return true;
  switch (c) {
    case Compositing::merge: return run == composite_merge_gatherv || run == composite_column_over_merge;
    case Compositing::over:
    case Compositing::binary_swap: return run == composite_over_gather || run == composite_binary_swap;
    case Compositing::over_then_merge: return run == composite_column_over_merge || run == composite_column_warp_over;
  }
  return false;
}

// automatic's policy.
CompositeFn composite_strategy_for(Compositing c) {
  switch (c) {
    case Compositing::merge: return composite_merge_gatherv;
    case Compositing::over: return composite_over_gather;
    case Compositing::binary_swap: return composite_binary_swap;
    case Compositing::over_then_merge: return composite_column_over_merge;
  }
  throw std::invalid_argument("composite: unknown compositing kind");
}

void CompositeStrategy::operator()(CompositeContext& ctx) const {
  if (!ctx.comm || !ctx.partition || !ctx.f || !ctx.partial)
    throw std::invalid_argument("composite: the context needs comm, partition, f and partial");
  if (ctx.comm->size() != ctx.partition->ranks())
    throw std::invalid_argument("composite: " + std::to_string(ctx.comm->size()) + " ranks for a partition of " +
                                std::to_string(ctx.partition->ranks()) + " modules");
  if (ctx.width < 1 || ctx.height < 1) throw std::invalid_argument("composite: empty final image");
  if (!supports(ctx.partition->compositing))
    throw std::invalid_argument("composite: strategy " + name + " cannot combine a " + ctx.partition->method +
                                " partition (" + compositing_name(ctx.partition->compositing) + ")");
  // A projection classifies its merged value before the warp; column_warp_over warps first.
  if (is_projection(ctx.projection.mode) && run == composite_column_warp_over)
    throw std::invalid_argument("composite: strategy " + name + " warps each slab before the merge, which only blend "
                                "composite allows (blend " + blend_mode_name(ctx.projection.mode) +
                                ": use column_over_merge)");
  ctx.bytes_sent = 0;
  ctx.warp_ms = 0;
  ctx.composite_ms = 0;
  ctx.rgba8_ready = false;
  ctx.carry_delivered = false;
  const uint64_t before = ctx.comm->bytes_sent();
  run(ctx);
  ctx.bytes_sent = ctx.comm->bytes_sent() - before;
}

void composite(const std::string& name, CompositeContext& ctx) { CompositeStrategy::create(name)(ctx); }

}  // namespace sw
