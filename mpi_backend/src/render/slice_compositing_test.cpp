// Rows taken straight from the voxel runs (composite_row_direct) against the fetched lines' blocks:
// the same bits for every pixel, on shaded grey and colour records, with and without early termination.
#include "render/slice_compositing.h"

#include <gtest/gtest.h>

#include <cstring>
#include <vector>

#include "composite_by_hand.h"
#include "phantoms.h"
#include "render/classification.h"
#include "render/rle.h"
#include "view/view.h"

namespace sw {
namespace {

// The samples a run forced onto the direct rows (direct_rows 1) must have blended there: all of them,
// or none in a build without direct rows (SW_PORTABLE: no AVX2 and FMA), where the request falls back to
// the block path and the comparisons below then check that fallback's bits.
uint64_t forced_direct(const CompositeStats& s) { return composite_has_direct_rows() ? s.voxels_composited : 0; }

TEST(SliceCompositing, DirectRowsGiveTheBlocksBits) {
  const Volume vol = test::make_blobs(40, 36, 30);
  const std::vector<uint16_t> normals = compute_normals(vol);
  const TransferFunction tfs[2] = {test::step_tf(90, 0.9, true), test::ramp_tf(true, true)};
  int views = 0;
  for (const TransferFunction& tf : tfs)
    for (float ert : {0.95f, 1.0f})
      for (double az : {0.0, 17.0, 63.0, 135.0, 250.0}) {
        View view;
        view.azimuth = az;
        view.elevation = 25;
        view.width = view.height = 64;
        const test::ComposedByHand blocks = test::composite_by_hand(vol, tf, view, normals, 0.05f, ert, 0),
                                   direct = test::composite_by_hand(vol, tf, view, normals, 0.05f, ert, 1);
        ASSERT_EQ(blocks.inter.pixels.size(), direct.inter.pixels.size());
        EXPECT_EQ(std::memcmp(blocks.inter.pixels.data(), direct.inter.pixels.data(),
                              blocks.inter.pixels.size() * sizeof(float)), 0)
            << "az " << az << " ert " << ert << " channels " << blocks.inter.channels;
        EXPECT_EQ(blocks.inter.open_bits, direct.inter.open_bits);
        EXPECT_EQ(blocks.stats.voxels_composited, direct.stats.voxels_composited);
        EXPECT_GT(blocks.stats.voxels_composited, 0u);
        // Which path ran: every sample of the forced run went through the direct rows, none of the other.
        EXPECT_EQ(direct.stats.direct_composited, forced_direct(direct.stats));
        EXPECT_EQ(blocks.stats.direct_composited, 0u);
        views += blocks.inter.channels;
      }
  EXPECT_EQ(views, 5 * 2 * (2 + 4));  // both a grey and a colour transfer function
}

// Direct rows of grey shaded records take two neighbouring open pixels in one vector; one at a
// time (direct_pairs false) and the blocks must give the same bits. Views with fu = 0 and fu > 0
// (the left taps carried from pixel to pixel), ERT on and off.
TEST(SliceCompositing, DirectPairsGiveTheSinglePixelsBits) {
  const Volume vol = test::make_blobs(40, 36, 30);
  const std::vector<uint16_t> normals = compute_normals(vol);
  const TransferFunction tf = test::step_tf(90, 0.9, true);
  int grey_views = 0;
  for (float ert : {0.95f, 1.0f})
    for (double el : {0.0, 25.0})
      for (double az : {0.0, 17.0, 63.0, 90.0, 135.0, 250.0}) {
        View view;
        view.azimuth = az;
        view.elevation = el;
        view.width = view.height = 64;
        const test::ComposedByHand blocks = test::composite_by_hand(vol, tf, view, normals, 0.05f, ert, 0),
                                   pairs = test::composite_by_hand(vol, tf, view, normals, 0.05f, ert, 1, true),
                                   single = test::composite_by_hand(vol, tf, view, normals, 0.05f, ert, 1, false);
        ASSERT_EQ(pairs.inter.pixels.size(), single.inter.pixels.size());
        ASSERT_EQ(pairs.inter.pixels.size(), blocks.inter.pixels.size());
        EXPECT_EQ(std::memcmp(pairs.inter.pixels.data(), single.inter.pixels.data(),
                              pairs.inter.pixels.size() * sizeof(float)), 0)
            << "az " << az << " el " << el << " ert " << ert;
        EXPECT_EQ(std::memcmp(pairs.inter.pixels.data(), blocks.inter.pixels.data(),
                              pairs.inter.pixels.size() * sizeof(float)), 0)
            << "az " << az << " el " << el << " ert " << ert;
        EXPECT_EQ(pairs.inter.open_bits, single.inter.open_bits);
        EXPECT_EQ(pairs.inter.open_bits, blocks.inter.open_bits);
        EXPECT_EQ(pairs.stats.voxels_composited, single.stats.voxels_composited);
        EXPECT_EQ(pairs.stats.voxels_composited, blocks.stats.voxels_composited);
        EXPECT_EQ(pairs.stats.opaque_skipped, single.stats.opaque_skipped);
        EXPECT_GT(pairs.stats.voxels_composited, 0u);
        EXPECT_EQ(pairs.stats.direct_composited, forced_direct(pairs.stats));
        EXPECT_EQ(single.stats.direct_composited, forced_direct(single.stats));
        EXPECT_EQ(blocks.stats.direct_composited, 0u);
        grey_views += pairs.inter.channels == 2;
      }
  EXPECT_EQ(grey_views, 2 * 2 * 6);  // the pair path is grey only
}

}  // namespace
}  // namespace sw
