// automatic.cpp: the automatic strategy: the one the partition's compositing kind calls for.
//
// The policy lives in composite_strategy_for (select.cpp): merge -> merge_gatherv,
// over -> over_gather, binary_swap -> binary_swap, over_then_merge -> column_over_merge.
#include "composite/strategies.h"

namespace sw {

void composite_automatic(CompositeContext& ctx) { composite_strategy_for(ctx.partition->compositing)(ctx); }

}  // namespace sw
