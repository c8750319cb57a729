// crop_clip_test.cpp: the crop box and clip planes, voxel by voxel and through the serial renderer.
#include "render/crop_clip.h"

#include <gtest/gtest.h>

#include <memory>

#include "phantoms.h"
#include "render/renderer.h"

namespace sw {
namespace {

// line_range agrees with contains on every line of every principal axis.
void expect_lines_match(const VoxelRegion& r, std::array<int, 3> dims) {
  for (int k_axis = 0; k_axis < 3; ++k_axis) {
    const int ai = (k_axis + 1) % 3, aj = (k_axis + 2) % 3;
    for (int k = 0; k < dims[k_axis]; ++k)
      for (int j = 0; j < dims[aj]; ++j) {
        int a = 0, b = 0;
        r.line_range(k_axis, j, k, &a, &b);
        for (int i = 0; i < dims[ai]; ++i) {
          int idx[3];
          idx[ai] = i, idx[aj] = j, idx[k_axis] = k;
          ASSERT_EQ(r.contains(idx[0], idx[1], idx[2]), i >= a && i < b)
              << "axis " << k_axis << " line (" << j << ", " << k << ") voxel " << i << " range [" << a << ", " << b << ")";
        }
      }
  }
}

TEST(CropClip, LineRangesAreExactlyTheVoxelsKept) {
  const std::array<int, 3> dims{17, 12, 9};
  const Vec3 spacing{1, 1.3, 2.1};
  CropBox crop;
  crop.min = {0.1, 0.2, 0};
  crop.max = {0.83, 1, 0.71};
  const std::vector<ClipPlane> planes = {{{1, 2, -0.5}, 1.7}, {{-0.3, 0, 1}, 2.5}, {{0, -1, 0}, 4}, {{0, 0, 1}, 0}};
  expect_lines_match(VoxelRegion(dims, spacing, crop, {}), dims);
  expect_lines_match(VoxelRegion(dims, spacing, CropBox{}, planes), dims);
  expect_lines_match(VoxelRegion(dims, spacing, crop, planes), dims);
  EXPECT_TRUE(VoxelRegion(dims, spacing, CropBox{}, {}).everything());
  EXPECT_FALSE(VoxelRegion(dims, spacing, crop, {}).everything());
}

TEST(CropClip, CropBoxAndPlaneKeepVoxelsByTheirCentres) {
  const std::array<int, 3> dims{32, 8, 8};
  CropBox left;
  left.max = {0.5, 1, 1};
  const VoxelRegion crop(dims, {1, 1, 1}, left, {});
  EXPECT_TRUE(crop.contains(15, 3, 3));
  EXPECT_FALSE(crop.contains(16, 3, 3));
  // normal . (p - centre) > 0 removed: the centre is at x = 15.5, so x <= 15 stays.
  const VoxelRegion clip(dims, {1, 1, 1}, CropBox{}, {{{2, 0, 0}, 0}});
  EXPECT_TRUE(clip.contains(15, 0, 7));
  EXPECT_FALSE(clip.contains(16, 0, 7));
  // Offset in physical units: spacing 2 along x moves the cut by 1.5 / 2 voxels.
  const VoxelRegion shifted({32, 8, 8}, {2, 1, 1}, CropBox{}, {{{1, 0, 0}, 1.5}});
  EXPECT_TRUE(shifted.contains(16, 0, 0));
  EXPECT_FALSE(shifted.contains(17, 0, 0));
}

// Pixels strictly inside the image of voxel columns [x0, x1] (all rows).
struct Columns {
  int u0, u1;
};
Columns columns_of(const Volume& vol, const View& view, double x0, double x1) {
  const Affine3 m = image_from_voxel(view, vol.dims, vol.spacing);
  const Vec3 c{0, (vol.dims[1] - 1) * 0.5, (vol.dims[2] - 1) * 0.5};
  const double a = m.apply({x0, c.y, c.z}).x, b = m.apply({x1, c.y, c.z}).x;
  return {int(std::ceil(std::min(a, b))) + 1, int(std::floor(std::max(a, b)))};
}

// A crop to the left half (and the clip plane that removes the same voxels) leaves the
// right half of the image empty, and the left half equal to the uncropped render where
// rays stay inside it (looking along z, every ray stays in its column of voxels).
TEST(CropClip, LeftHalfCropAndClipLeaveTheRightHalfEmptyAndTheLeftUnchanged) {
  const Volume v = test::make_blobs(32, 26, 20, {1, 1, 1.5});
  Renderer r(std::make_shared<Volume>(v));
  for (const bool shaded : {false, true}) {
    r.set_transfer_function(test::ramp_tf(true, shaded));
    View view;
    view.width = 64;
    view.height = 60;
    const Image whole = r.render(view, RenderOptions{});
    RenderOptions crop, clip;
    crop.crop.max = {0.5, 1, 1};
    clip.clip_planes = {{{1, 0, 0}, 0}};  // x > centre removed
    const Image left = r.render(view, crop), clipped = r.render(view, clip);
    EXPECT_EQ(left.rgba, clipped.rgba) << "the same voxels go";
    const Columns keep = columns_of(v, view, 0, 15), gone = columns_of(v, view, 16, 31);
    ASSERT_GT(keep.u1 - keep.u0, 10);
    double kept_alpha = 0;
    for (int y = 0; y < view.height; ++y) {
      for (int x = 0; x < view.width; ++x) {
        const float* p = left.pixel(x, y);
        if (x >= gone.u0) {
          for (int c = 0; c < 4; ++c) ASSERT_EQ(p[c], 0.0f) << "right half at " << x << ", " << y;
        } else if (x >= keep.u0 && x < keep.u1) {
          for (int c = 0; c < 4; ++c) ASSERT_EQ(p[c], whole.pixel(x, y)[c]) << "left half at " << x << ", " << y;
          kept_alpha += p[3];
        }
      }
    }
    EXPECT_GT(kept_alpha, 10.0) << "the left half must hold something";
  }
}

// An oblique plane and a crop box remove exactly the voxels contains() says: the image equals
// the render of the volume with those voxels set to a transparent value (unshaded: normals
// of the neighbours would differ).
TEST(CropClip, ObliquePlaneEqualsMaskingTheVoxelsForEveryPrincipalAxis) {
  Volume v = test::make_blobs(27, 23, 19, {1, 1.2, 1.5});
  CropBox box;
  box.min = {0.1, 0, 0.2};
  box.max = {0.9, 0.75, 1};
  const std::vector<ClipPlane> planes = {{{0.6, -0.8, 0.3}, 1.5}, {{0, 0.2, -1}, 6}};
  const VoxelRegion region(v.dims, v.spacing, box, planes);
  Volume masked = v;
  for (int z = 0; z < v.dims[2]; ++z)
    for (int y = 0; y < v.dims[1]; ++y)
      for (int x = 0; x < v.dims[0]; ++x)
        if (!region.contains(x, y, z)) masked.data[masked.index(x, y, z)] = 0;  // ramp_tf: transparent below 10
  Renderer clipped(std::make_shared<Volume>(v)), reference(std::make_shared<Volume>(masked));
  clipped.set_transfer_function(test::ramp_tf(true, false));
  reference.set_transfer_function(test::ramp_tf(true, false));
  RenderOptions o;
  o.crop = box;
  o.clip_planes = planes;
  for (double az : {0.0, 40.0, 95.0, 200.0})
    for (double el : {0.0, 70.0}) {
      View view;
      view.azimuth = az;
      view.elevation = el;
      view.width = 50;
      view.height = 44;
      EXPECT_EQ(clipped.render(view, o).rgba, reference.render(view, RenderOptions{}).rgba) << az << " " << el;
    }
}

}  // namespace
}  // namespace sw
