// metrics_test.cpp: overlap, bytes moved and final ownership counted as documented.
#include "partition/metrics.h"

#include <gtest/gtest.h>

#include "partition/testing.h"

namespace sw {
namespace {

TEST(PartitionMetrics, MergeMethodsNeitherOverlapNorExchange) {
  View v;
  v.azimuth = 30;
  v.elevation = 20;
  v.width = v.height = 80;
  std::array<int, 3> d{40, 36, 30};
  ViewFactorization f = test::view_factorization(v, d, Vec3{1, 1, 1});
  for (const char* method : {"sheared", "1d", "1d-balanced"}) {
    PartitionOptions o;
    o.ranks = 6;
    Partition p = make_partition(method, f, o);
    PartitionMetrics m = partition_metrics(p, f, v.width, v.height);
    EXPECT_EQ(m.overlap_pixels, 0) << method;
    EXPECT_EQ(m.exchange_bytes, 0) << method;
    EXPECT_GT(m.gather_bytes, 0);
    EXPECT_EQ(m.mean_voxels, double(40 * 36 * 30) / 6);
    EXPECT_GE(m.voxel_imbalance(), 1.0);
  }
}

TEST(PartitionMetrics, SliceOverlapsAlmostFully) {
  ViewFactorization f = test::sheared_factorization(30, 20, 16, 0.25, 0.0);
  PartitionOptions o;
  o.ranks = 4;
  o.cut_axis = CutAxis::u;
  Partition p = make_partition("slice", f, o);
  PartitionMetrics m = partition_metrics(p, f, 40, 30);
  // Four slabs of 4 slices: each region is 30 + 1 + (shift within the slab) wide and 21 high, the
  // intersections most of that: well over 3 full slice footprints of extra blending.
  EXPECT_GT(m.overlap_pixels, 3 * 30 * 20);
  EXPECT_GT(m.exchange_bytes, 0);
  EXPECT_EQ(m.voxel_imbalance(), 1.0);
  Partition s = make_partition("sheared", f, o);
  EXPECT_GT(partition_metrics(s, f, 40, 30).voxel_imbalance(), 1.0) << "sheared strips are unequal";
}

TEST(PartitionMetrics, OwnerMapAgreesWithFinalOwner) {
  View v;
  v.azimuth = -70;
  v.elevation = 35;
  v.roll = 10;
  v.width = 50;
  v.height = 40;
  std::array<int, 3> d{20, 30, 25};
  ViewFactorization f = test::view_factorization(v, d, Vec3{1, 2, 1});
  for (const std::string& method : partition_method_names()) {
    PartitionOptions o;
    o.ranks = 5;
    Partition p = make_partition(method, f, o);
    std::vector<int> map = final_owner_map(p, f, v.width, v.height);
    for (int r = 0; r < v.height; ++r)
      for (int c = 0; c < v.width; ++c) ASSERT_EQ(map[size_t(r) * v.width + c], final_owner(p, f, c, r)) << method;
  }
}

}  // namespace
}  // namespace sw
