// cost_projection_test.cpp: the projections summed over the ranks' slabs equal the whole volume's.
#include "engine/cost_projection.h"

#include <gtest/gtest.h>

#include <mutex>

#include "comm/loopback_comm.h"
#include "phantoms.h"
#include "transfer/transfer_function.h"

namespace sw {
namespace {

// A blob volume, its classes, a ramp TF, and two regions: everything, and a crop with a clip plane.
struct Scene {
  Volume v = test::make_blobs(23, 17, 19);
  ClassQuantizer q = make_quantizer(v);
  ClassificationTable table = build_classification_table(test::ramp_tf(false, false), v, q, false);
  std::vector<uint16_t> cls = quantize_volume(v, q);
  VoxelRegion everything, cropped{v.dims, v.spacing, CropBox{{0.1, 0.2, 0}, {0.8, 1, 0.7}}, {{{1, -0.5, 0.3}, 2}}};

  // The projections by definition: voxels above the threshold inside the region (a cropped or
  // clipped voxel costs nothing).
  CostProjections expected(float min_opacity, const VoxelRegion& region) const {
    std::vector<uint8_t> mask(cls.size());
    for (int z = 0; z < v.dims[2]; ++z)
      for (int y = 0; y < v.dims[1]; ++y)
        for (int x = 0; x < v.dims[0]; ++x) {
          const size_t n = v.index(x, y, z);
          mask[n] = table.alpha[cls[n]] > min_opacity && region.contains(x, y, z);
        }
    return cost_projections(mask, v.dims);
  }
};

TEST(CostProjection, SlabsSummedOverRanksEqualTheWholeVolume) {
  const Scene sc;
  const Volume& v = sc.v;
  const float min_opacity = 0.02f;
  for (const VoxelRegion* region : {&sc.everything, &sc.cropped}) {
    const CostProjections want = sc.expected(min_opacity, *region);
    ASSERT_GT(want.total, 0);
    for (int P : {1, 2, 3, 5}) {
      std::mutex m;
      run_loopback(P, [&](Communicator& comm) {
        const SlabRange range = home_slab(v.dims[2], P, comm.rank());
        const int za = std::max(0, range.z_begin - 1), zb = std::min(v.dims[2], range.z_end + 1);
        Volume slab = v;  // slices [za, zb) of v
        slab.dims[2] = zb - za;
        const size_t plane = size_t(v.dims[0]) * v.dims[1];
        slab.data.assign(v.data.begin() + plane * za, v.data.begin() + plane * zb);
        const HomeSlab home = classify_slab(slab, za, v.dims, range, sc.q);
        const CostProjections got = gather_cost_projections(comm, home, sc.table.alpha, min_opacity, region);
        std::lock_guard<std::mutex> lock(m);
        EXPECT_EQ(got.total, want.total) << "P=" << P;
        for (int a = 0; a < 3; ++a) EXPECT_EQ(got.along[a], want.along[a]) << "P=" << P << " axis " << a;
      });
    }
  }
}

// The replicated residency cuts on the projections of the axis in use, read from its
// encoding: they must equal the mask's (merged gaps, crop and clip included).
template <class Voxel>
void check_from_encoding() {
  const Scene sc;
  const Volume& v = sc.v;
  const ClassificationTable& table = sc.table;
  for (float min_opacity : {0.0f, 0.02f, 0.3f}) {
    for (const VoxelRegion* region : {&sc.everything, &sc.cropped}) {
      const CostProjections want = sc.expected(min_opacity, *region);
      ASSERT_GT(want.total, 0);
      for (int k = 0; k < 3; ++k) {
        EncodeInput in;
        in.classes = sc.cls.data();
        in.dims = v.dims;
        in.alpha = &table.alpha;
        in.min_opacity = min_opacity;
        in.axis_k = k;
        in.region = region;
        const RleVolume<Voxel> rle = encode_rle<Voxel>(in);
        size_t merged = 0;  // the test means something only if some gap was merged into a run
        for (const Voxel& vox : rle.voxels) merged += vox.cls == table.alpha.size();
        if (min_opacity == 0.02f && region == &sc.everything) {
          EXPECT_GT(merged, 0u) << "axis " << k;
        }
        const CostProjections got =
            cost_projections_from_encoding(AnyRle(rle), v.dims, static_cast<uint16_t>(table.alpha.size()));
        const int i = (k + 1) % 3, j = (k + 2) % 3;
        EXPECT_EQ(got.total, want.total) << "axis " << k;
        EXPECT_EQ(got.along[i], want.along[i]) << "axis " << k << " lines";
        EXPECT_EQ(got.along[j], want.along[j]) << "axis " << k << " columns";
        EXPECT_TRUE(got.along[k].empty());
        // Slice range by slice range (an axis encoded a part at a time): the same tables.
        CostProjections parts;
        const int nk = v.dims[k];
        for (int k0 = 0; k0 < nk; k0 += 3)
          add_cost_projection_slices(AnyRle(rle), v.dims, static_cast<uint16_t>(table.alpha.size()), k0,
                                     std::min(nk, k0 + 3), &parts);
        EXPECT_EQ(parts.total, want.total) << "axis " << k << " in parts";
        EXPECT_EQ(parts.along[i], want.along[i]) << "axis " << k << " lines in parts";
        EXPECT_EQ(parts.along[j], want.along[j]) << "axis " << k << " columns in parts";
        // The cut tables of both cut axes of this principal axis are the mask's.
        for (int line_axis : {i, j}) {
          const ColumnCost a = column_cost(got, k, line_axis), b = column_cost(want, k, line_axis);
          EXPECT_EQ(a.count, b.count) << "axis " << k << " cut along " << line_axis;
        }
      }
    }
  }
}

TEST(CostProjection, FromTheEncodingEqualsTheMaskUnshaded) { check_from_encoding<VoxelUnshaded>(); }
TEST(CostProjection, FromTheEncodingEqualsTheMaskShaded) { check_from_encoding<VoxelShaded>(); }

TEST(CostProjection, FromAnEncodingOfPartOfTheVolumeThrows) {
  Volume v = test::make_blobs(9, 8, 7);
  const ClassQuantizer q = make_quantizer(v);
  const ClassificationTable table = build_classification_table(test::ramp_tf(false, false), v, q, false);
  const std::vector<uint16_t> cls = quantize_volume(v, q);
  EncodeInput in;
  in.classes = cls.data();
  in.dims = v.dims;
  in.alpha = &table.alpha;
  in.k_begin = 2;
  const AnyRle part = encode_rle<VoxelUnshaded>(in);
  EXPECT_THROW(cost_projections_from_encoding(part, v.dims, static_cast<uint16_t>(table.alpha.size())),
               std::invalid_argument);
  EXPECT_THROW(cost_projections_from_encoding(AnyRle{}, v.dims, 0), std::invalid_argument);
}

}  // namespace
}  // namespace sw
