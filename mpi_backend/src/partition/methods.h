// methods.h: the partition methods, one per file, all with the PartitionFn signature (chosen in select.cpp).
#pragma once

#include <optional>
#include <vector>

#include "partition/column_cost.h"
#include "partition/cut_frame.h"
#include "partition/partition.h"
#include "partition/time_cost.h"

namespace sw {

Partition partition_slice(const ViewFactorization& f, const PartitionOptions& o);        // slice.cpp
Partition partition_volume(const ViewFactorization& f, const PartitionOptions& o);       // volume.cpp
Partition partition_sheared(const ViewFactorization& f, const PartitionOptions& o);      // sheared.cpp
Partition partition_1d(const ViewFactorization& f, const PartitionOptions& o);           // partition_1d.cpp
Partition partition_2d(const ViewFactorization& f, const PartitionOptions& o);           // partition_2d.cpp
Partition partition_1d_balanced(const ViewFactorization& f, const PartitionOptions& o);  // balanced.cpp
Partition partition_2d_balanced(const ViewFactorization& f, const PartitionOptions& o);  // balanced.cpp

// What the 1d/2d cuts equalize.
enum class CutWeight {
  voxels,          // raw voxel count (the paper)
  nontransparent,  // non-transparent voxels (balanced.cpp), raw voxels breaking ties
};

// Strip boundaries b_0 = 0 .. b_parts = extent along the cut axis.
// shares: PartitionOptions::strip_shares; time: the balanced weighting's time model (null: raw counts);
// rows: slabs per strip (2d).
std::vector<int> strip_cuts(const CutFrame& fr, const ColumnCost& cost, int parts, CutWeight w,
                            const std::vector<double>& shares = {}, const StripTime* time = nullptr,
                            int rows = 1);  // partition_1d.cpp
// Slab boundaries k_0 = 0 .. k_parts = nk inside strip `strip`.
std::vector<int> slab_cuts(const CutFrame& fr, const ColumnCost& cost, Range strip, int parts, CutWeight w,
                           const StripTime* time = nullptr);  // partition_2d.cpp
// The balanced weights (balanced.cpp): on the predicted time when `time` is given, else on the
// non-transparent count (no cost projections, or a transparent volume: the paper's cuts).
std::vector<int> balanced_strip_cuts(const CutFrame& fr, const ColumnCost& cost, int parts,
                                     const std::vector<double>& shares, const StripTime* time, int rows);
std::vector<int> balanced_slab_cuts(const CutFrame& fr, const ColumnCost& cost, Range strip, int parts,
                                    const StripTime* time);
// The largest predicted module time of partition p (time_cost.h, the options' cost and work).
double predicted_slowest_ns(const Partition& p, const ViewFactorization& f, const PartitionOptions& o);
// The balanced methods' time model for frame fr, or nothing when there is no cost to balance.
std::optional<StripTime> balanced_time(const ViewFactorization& f, const CutFrame& fr, const ColumnCost& cost,
                                       const PartitionOptions& o);

// The 1d and 2d builders behind both weightings.
Partition build_1d(const ViewFactorization& f, const PartitionOptions& o, const char* name, CutWeight w);
Partition build_2d(const ViewFactorization& f, const PartitionOptions& o, const char* name, CutWeight w);

// Sets final_lo/final_hi/owns_final of merge strips given in strip order.
void assign_strip_ownership(const std::vector<Module*>& strips);

// Appends one full-depth merge strip per interval [cuts[p], cuts[p+1]) as rank p
// and assigns their final pixels (sheared and 1d differ only in the cuts).
void add_merge_strips(Partition& part, const CutFrame& fr, const ColumnCost& cost, const std::vector<int>& cuts);

// Gives the non-empty modules (in rank order) equal-width final tiles of the
// intermediate image (over / binary_swap methods); empty modules own nothing.
void assign_tiles(Partition& p);

}  // namespace sw
