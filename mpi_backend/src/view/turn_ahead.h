// turn_ahead.h: where a view that keeps turning as it did is a few frames on, and the first of those
// frames whose principal axis differs from this one's.
//
// The turn from the previous frame to this one, D = R_now R_prev^T (world_from_volume rotations), is
// applied again and again: the view n frames on is R_n = D^n R_now. An orbit at a steady step, a drag
// that keeps its direction and the two-axis orbits of the benchmarks all turn by the same D each frame.
// The distributed residency uses it to move the modules of the axis the view turns to before the turn
// (Engine::place_modules_ahead), so that the frame which turns finds them in place.
#pragma once

#include <array>

#include "geom/vec.h"
#include "view/view.h"

namespace sw {

// TurnAhead Definition
struct TurnAhead {
  int frames = 0;  // frames on to the first whose principal axis differs (1: the next); 0: none within the horizon
  View view;       // that frame's view (an explicit rotation; zoom and size as now's)
  double step_degrees = 0;  // the turn per frame, as one rotation's angle
};

// The first frame within `horizon` frames whose principal axis (factorize) differs from now's, if the
// view keeps turning by the turn from `previous` (the frame before's rotation) to now. A view that does
// not move (D the identity) turns nowhere: frames 0. step_degrees is set either way.
TurnAhead turn_ahead(const View& now, const Mat3& previous, std::array<int, 3> dims, Vec3 spacing, int horizon);

}  // namespace sw
