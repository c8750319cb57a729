// Rows taken straight from the voxel runs (composite_row_direct) against the fetched lines' blocks:
// the same bits for every pixel, on shaded grey and colour records, with and without early termination.
#include "render/slice_compositing.h"

#include <gtest/gtest.h>

#include <cstring>
#include <vector>

#include "phantoms.h"
#include "render/classification.h"
#include "render/rle.h"
#include "view/view.h"

namespace sw {
namespace {

struct Composited {
  IntermediateImage inter;
  uint64_t voxels = 0;
};

Composited composite(const Volume& vol, const TransferFunction& tf, const View& view, float ert, int direct_rows) {
  const ClassQuantizer q = make_quantizer(vol, tf, 0);
  const std::vector<uint16_t> classes = quantize_volume(vol, q);
  const std::vector<uint16_t> normals = compute_normals(vol);
  const ClassificationTable table = build_classification_table(tf, vol, q, true);
  const ViewFactorization f = factorize(image_from_voxel(view, vol.dims, vol.spacing), vol.dims, vol.spacing);
  EncodeInput in;
  in.classes = classes.data();
  in.normals = normals.data();
  in.dims = vol.dims;
  in.alpha = &table.alpha;
  in.min_opacity = 0.05f;
  in.axis_k = f.axis_k;
  FrameTables frame;
  build_frame_tables(table, f.sample_length, view.world_from_volume_rotation(), &frame);
  Composited out;
  out.inter.reset(0, 0, f.inter_width, f.inter_height, table.grey ? 2 : 4);
  CompositeStats cs;
  cs.direct_rows = direct_rows;
  composite_slices(encode_rle<VoxelShaded>(in), f, frame, ert, 0, f.nk, out.inter, &cs);
  out.voxels = cs.voxels_composited;
  return out;
}

TEST(SliceCompositing, DirectRowsGiveTheBlocksBits) {
  const Volume vol = test::make_blobs(40, 36, 30);
  const TransferFunction tfs[2] = {test::step_tf(90, 0.9, true), test::ramp_tf(true, true)};
  int views = 0;
  for (const TransferFunction& tf : tfs)
    for (float ert : {0.95f, 1.0f})
      for (double az : {0.0, 17.0, 63.0, 135.0, 250.0}) {
        View view;
        view.azimuth = az;
        view.elevation = 25;
        view.width = view.height = 64;
        const Composited blocks = composite(vol, tf, view, ert, 0), direct = composite(vol, tf, view, ert, 1);
        ASSERT_EQ(blocks.inter.pixels.size(), direct.inter.pixels.size());
        EXPECT_EQ(std::memcmp(blocks.inter.pixels.data(), direct.inter.pixels.data(),
                              blocks.inter.pixels.size() * sizeof(float)), 0)
            << "az " << az << " ert " << ert << " channels " << blocks.inter.channels;
        EXPECT_EQ(blocks.inter.open_bits, direct.inter.open_bits);
        EXPECT_EQ(blocks.voxels, direct.voxels);
        EXPECT_GT(blocks.voxels, 0u);
        views += blocks.inter.channels;
      }
  EXPECT_EQ(views, 5 * 2 * (2 + 4));  // both a grey and a colour transfer function
}

}  // namespace
}  // namespace sw
