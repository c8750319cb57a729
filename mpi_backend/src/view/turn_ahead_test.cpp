#include "view/turn_ahead.h"

#include <gtest/gtest.h>

#include <cmath>

#include "view/factorization.h"

namespace sw {
namespace {

int axis_of(const View& v, std::array<int, 3> dims, Vec3 spacing) {
  return factorize(image_from_voxel(v, dims, spacing), dims, spacing).axis_k;
}

View at(double azimuth, double elevation) {
  View v;
  v.azimuth = azimuth;
  v.elevation = elevation;
  return v;
}

// An orbit at a steady step: the predicted turn is the frame the orbit itself turns at, found by
// stepping the angles (1:1:2 voxels put CThead's z-to-x switch near 27 degrees, not 45), also for the
// benchmarks' two-axis orbits.
TEST(TurnAhead, AnOrbitAtASteadyStepTurnsWhereItsOwnFramesDo) {
  const std::array<int, 3> dims{64, 60, 30};
  const Vec3 spacing{1, 1, 2};
  struct Orbit {
    double az0, el0, daz, del;
  };
  int near_two_axis = 0;  // two-axis starts with a turn near (checked below)
  for (const Orbit o : {Orbit{0, 15, 1, 0}, Orbit{0, 15, 10, 0}, Orbit{100, 0, -3, 0}, Orbit{0, -30, 3, 2},
                        Orbit{10, 20, 0, 1.5}}) {
    SCOPED_TRACE("orbit from " + std::to_string(o.az0) + ", " + std::to_string(o.el0) + " by " +
                 std::to_string(o.daz) + ", " + std::to_string(o.del));
    for (int start = 1; start < 40; ++start) {
      const View before = at(o.az0 + (start - 1) * o.daz, o.el0 + (start - 1) * o.del);
      const View now = at(o.az0 + start * o.daz, o.el0 + start * o.del);
      int expected = 0;  // the orbit's own next turn within 30 frames
      for (int n = 1; n <= 30 && !expected; ++n)
        if (axis_of(at(o.az0 + (start + n) * o.daz, o.el0 + (start + n) * o.del), dims, spacing) !=
            axis_of(now, dims, spacing))
          expected = n;
      const TurnAhead t = turn_ahead(now, before.world_from_volume_rotation(), dims, spacing, 30);
      if (o.del == 0) { EXPECT_NEAR(t.step_degrees, std::fabs(o.daz), 1e-6); }
      if (o.daz == 0) { EXPECT_NEAR(t.step_degrees, std::fabs(o.del), 1e-6); }
      if (o.daz == 0 || o.del == 0) {
        // About one axis the turn per frame is one rotation: the prediction is the orbit's own frame.
        ASSERT_EQ(t.frames, expected) << "from frame " << start;
        if (!expected) continue;
        const View real = at(o.az0 + (start + expected) * o.daz, o.el0 + (start + expected) * o.del);
        const Mat3 a = t.view.world_from_volume_rotation(), b = real.world_from_volume_rotation();
        for (int r = 0; r < 3; ++r)
          for (int c = 0; c < 3; ++c) EXPECT_NEAR(a.m[r][c], b.m[r][c], 1e-9) << "the predicted view is the orbit's";
        EXPECT_EQ(axis_of(t.view, dims, spacing), axis_of(real, dims, spacing));
      } else if (expected >= 1 && expected <= 8) {
        // About two (azimuth and elevation both stepping) the turn per frame drifts: far turns are missed or
        // misplaced, and a near one (a frame foresees it anew) is found within a frame, to the same axis.
        EXPECT_NEAR(t.frames, expected, 1) << "from frame " << start;
        const View real = at(o.az0 + (start + expected) * o.daz, o.el0 + (start + expected) * o.del);
        if (t.frames) { EXPECT_EQ(axis_of(t.view, dims, spacing), axis_of(real, dims, spacing)); }
        ++near_two_axis;
      }
    }
  }
  EXPECT_GE(near_two_axis, 2) << "the two-axis orbits must bring turns near";
}

TEST(TurnAhead, AViewThatDoesNotMoveTurnsNowhere) {
  const View v = at(30, 15);
  EXPECT_EQ(turn_ahead(v, v.world_from_volume_rotation(), {40, 40, 40}, {1, 1, 1}, 100).frames, 0);
  EXPECT_EQ(turn_ahead(v, v.world_from_volume_rotation(), {40, 40, 40}, {1, 1, 1}, 100).step_degrees, 0.0);
  // Turning, but not far enough within the horizon: none either.
  EXPECT_EQ(turn_ahead(at(1, 0), at(0, 0).world_from_volume_rotation(), {40, 40, 40}, {1, 1, 1}, 20).frames, 0);
  const TurnAhead t = turn_ahead(at(1, 0), at(0, 0).world_from_volume_rotation(), {40, 40, 40}, {1, 1, 1}, 50);
  EXPECT_GE(t.frames, 44);  // at 45 degrees (a tie resolves to x, the lower axis) or just past it
  EXPECT_LE(t.frames, 45);
  EXPECT_EQ(axis_of(t.view, {40, 40, 40}, {1, 1, 1}), 0);
}

}  // namespace
}  // namespace sw
