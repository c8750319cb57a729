// strategies.h: the compositing strategies, one per file, all with the CompositeFn signature (chosen in select.cpp).
#pragma once

#include "composite/compositor.h"

namespace sw {

void composite_merge_gatherv(CompositeContext& ctx);      // merge_gatherv.cpp
void composite_over_gather(CompositeContext& ctx);        // over_gather.cpp
void composite_binary_swap(CompositeContext& ctx);        // binary_swap.cpp
void composite_column_over_merge(CompositeContext& ctx);  // column_over_merge.cpp
void composite_column_warp_over(CompositeContext& ctx);   // column_warp_over.cpp (not exact: measured)
void composite_automatic(CompositeContext& ctx);          // automatic.cpp

}  // namespace sw
