// turn_ahead.cpp: the turn per frame applied again, frame by frame, until the principal axis changes.
#include "view/turn_ahead.h"

#include <algorithm>
#include <cmath>

#include "view/factorization.h"

namespace sw {

TurnAhead turn_ahead(const View& now, const Mat3& previous, std::array<int, 3> dims, Vec3 spacing, int horizon) {
  TurnAhead t;
  const Mat3 r_now = now.world_from_volume_rotation();
  const Mat3 d = r_now * transpose(previous);  // the turn per frame
  // Its angle: trace(D) = 1 + 2 cos(angle).
  const double c = std::clamp((d.m[0][0] + d.m[1][1] + d.m[2][2] - 1.0) / 2.0, -1.0, 1.0);
  t.step_degrees = std::acos(c) * 180.0 / 3.14159265358979323846;
  double moved = 0;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) moved = std::max(moved, std::fabs(d.m[r][c] - (r == c ? 1.0 : 0.0)));
  if (!(moved > 1e-12)) return t;  // not turning (or not finite)
  // Only the principal axis is needed of each frame on, not its whole factorization.
  auto axis_of = [&](const View& v) { return principal_axis(view_dir_voxel(image_from_voxel(v, dims, spacing).linear)); };
  const int axis = axis_of(now);
  View ahead = now;
  Mat3 r = r_now;
  for (int n = 1; n <= horizon; ++n) {
    r = d * r;
    ahead.rotation = r;
    if (axis_of(ahead) != axis) {
      t.frames = n;
      t.view = ahead;
      return t;
    }
  }
  return t;
}

}  // namespace sw
