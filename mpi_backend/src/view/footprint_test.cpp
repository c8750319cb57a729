// footprint_test.cpp: the covered fraction of axis-aligned, turned, zoomed and off-image views, by geometry.
#include "view/footprint.h"

#include <cmath>

#include <gtest/gtest.h>

namespace sw {
namespace {

View view_of(double azimuth, double zoom, int w, int h) {
  View v;
  v.azimuth = azimuth;
  v.zoom = zoom;
  v.width = w;
  v.height = h;
  return v;
}

TEST(Footprint, CubeFaceOnCoversHalfAtZoomOne) {
  // At zoom 1 the shorter side spans sqrt(2) extents (view.h): a face is 1/sqrt(2) of each side.
  EXPECT_NEAR(footprint_fraction(view_of(0, 1, 256, 256), {32, 32, 32}, {1, 1, 1}), 0.5, 1e-9);
  EXPECT_NEAR(footprint_fraction(view_of(0, 1, 200, 100), {32, 32, 32}, {1, 1, 1}), 0.25, 1e-9);
}

TEST(Footprint, TurnedCubeIsWiderAndZoomClipsToTheImage) {
  // Turned 45 degrees about y: sqrt(2) extents wide (the whole image width), one extent high.
  EXPECT_NEAR(footprint_fraction(view_of(45, 1, 256, 256), {32, 32, 32}, {1, 1, 1}), 1 / std::sqrt(2.0), 1e-9);
  EXPECT_NEAR(footprint_fraction(view_of(0, 0.5, 256, 256), {32, 32, 32}, {1, 1, 1}), 0.125, 1e-9);
  EXPECT_DOUBLE_EQ(footprint_fraction(view_of(0, 2, 256, 256), {32, 32, 32}, {1, 1, 1}), 1.0);
}

TEST(Footprint, SpacingShapesTheBox) {
  // A 32 x 32 x 16 box of spacing 1, 1, 2 is a cube.
  EXPECT_NEAR(footprint_fraction(view_of(30, 1, 128, 128), {32, 32, 16}, {1, 1, 2}),
              footprint_fraction(view_of(30, 1, 128, 128), {32, 32, 32}, {1, 1, 1}), 1e-9);
  // Flat along z, seen face-on along z: a square of 1/sqrt(2) sides.
  EXPECT_NEAR(footprint_fraction(view_of(0, 1, 64, 64), {32, 32, 2}, {1, 1, 1}), 0.5, 1e-9);
}

}  // namespace
}  // namespace sw
