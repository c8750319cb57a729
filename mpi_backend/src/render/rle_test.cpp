// rle_test.cpp: an encoding that copies lines from a previous one equals a fresh encoding.
#include "render/rle.h"

#include <gtest/gtest.h>

#include <cstring>

#include "phantoms.h"

namespace sw {
namespace {

template <class Voxel>
void expect_same(const RleVolume<Voxel>& a, const RleVolume<Voxel>& b) {
  ASSERT_EQ(a.line_runs, b.line_runs);
  ASSERT_EQ(a.runs.size(), b.runs.size());
  for (size_t n = 0; n < a.runs.size(); ++n) {
    EXPECT_EQ(a.runs[n].begin, b.runs[n].begin);
    EXPECT_EQ(a.runs[n].end, b.runs[n].end);
    EXPECT_EQ(a.runs[n].data, b.runs[n].data);
  }
  ASSERT_EQ(a.voxels.size(), b.voxels.size());
  EXPECT_EQ(0, std::memcmp(a.voxels.data(), b.voxels.data(), a.voxels.size() * sizeof(Voxel)));
  EXPECT_EQ(a.stored_voxels, b.stored_voxels);
  EXPECT_EQ(a.max_line_runs, b.max_line_runs);
}

TEST(Rle, LinesCopiedFromAPreviousEncodingEqualAFreshEncoding) {
  Volume v = test::make_blobs(27, 21, 15);
  const ClassQuantizer q = make_quantizer(v);
  const ClassificationTable table = build_classification_table(test::ramp_tf(true, true), v, q, true);
  const std::vector<uint16_t> cls = quantize_volume(v, q), nrm = compute_normals(v);
  for (int axis = 0; axis < 3; ++axis) {
    SCOPED_TRACE("axis " + std::to_string(axis));
    EncodeInput in;
    in.classes = cls.data();
    in.normals = nrm.data();
    in.dims = v.dims;
    in.alpha = &table.alpha;
    in.min_opacity = 0.05f;
    in.axis_k = axis;
    // The earlier encoding holds lines [2, 11) of slices [1, 9); the new one [5, 16) of [3, 12).
    EncodeInput old_in = in, new_in = in;
    old_in.j_begin = 2, old_in.j_end = 11, old_in.k_begin = 1, old_in.k_end = 9;
    new_in.j_begin = 5, new_in.j_end = 16, new_in.k_begin = 3, new_in.k_end = 12;
    const RleVolume<VoxelShaded> old = encode_rle<VoxelShaded>(old_in);
    const RleVolume<VoxelShaded> fresh = encode_rle<VoxelShaded>(new_in);
    int copied = 0;
    ReuseLines<VoxelShaded> reuse{&old, [&](int j, int k) {
                                    const bool in_old = j >= 2 && j < 11 && k >= 1 && k < 9;
                                    copied += in_old;
                                    return in_old;
                                  }};
    expect_same(encode_rle<VoxelShaded>(new_in, reuse), fresh);
    EXPECT_GT(copied, 0) << "the ranges overlap: some lines must come from the previous encoding";
  }
}

TEST(Rle, SlabsEncodedApartAndAppendedEqualTheWholeEncoding) {
  Volume v = test::make_blobs(25, 19, 23);
  const ClassQuantizer q = make_quantizer(v);
  const ClassificationTable table = build_classification_table(test::ramp_tf(false, false), v, q, false);
  const std::vector<uint16_t> cls = quantize_volume(v, q);
  for (int axis = 0; axis < 3; ++axis) {
    SCOPED_TRACE("axis " + std::to_string(axis));
    EncodeInput in;
    in.classes = cls.data();
    in.dims = v.dims;
    in.alpha = &table.alpha;
    in.axis_k = axis;
    const RleVolume<VoxelUnshaded> whole = encode_rle<VoxelUnshaded>(in);
    RleVolume<VoxelUnshaded> built;
    for (int k0 = 0; k0 < whole.nk; k0 += 4) {  // slabs of 4 slices, the last one shorter
      EncodeInput slab = in;
      slab.k_begin = k0;
      slab.k_end = std::min(whole.nk, k0 + 4);
      append_slices(built, encode_rle<VoxelUnshaded>(slab));
    }
    expect_same(built, whole);
    EncodeInput gap = in;
    gap.k_begin = 2;
    gap.k_end = 3;
    EXPECT_THROW(append_slices(built, encode_rle<VoxelUnshaded>(gap)), std::invalid_argument);
  }
}

}  // namespace
}  // namespace sw
