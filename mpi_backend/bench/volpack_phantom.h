// volpack_phantom.h: an asymmetric phantom and the orientation self-check run before the benchmark.
//
// The phantom is a 64^3 u8 volume: a grey core cube at the centre and three
// opaque markers 20 voxels out along +x (red, 8 voxels), +y (green, 6) and +z
// (blue, 4). For a view, each marker's centre must appear where
// image_from_voxel(view, dims, spacing) puts it, and a marker straight behind
// the core must be hidden (this checks the compositing order, i.e. which side
// is nearer the camera). The check reads an 8-bit premultiplied RGB image, so
// it applies to either renderer.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "transfer/transfer_function.h"
#include "render/volume.h"
#include "view/view.h"

namespace swbench {

// spacing: voxel size (anisotropic spacing exercises VolPack's per-axis contexts).
sw::Volume make_phantom(sw::Vec3 spacing = {1, 1, 1});
// Opaque above 0.2 of the range, unshaded: grey core, red/green/blue markers.
sw::TransferFunction phantom_transfer_function();
// az 0, 90, 180, 270 at elevation 0, az 0 at elevation 90 and az 30 at elevation 20; size x size pixels.
std::vector<sw::View> phantom_views(int size);

// Outcome for one marker in one view.
struct MarkerCheck {
  std::string name;            // "+x", "+y", "+z"
  bool expect_visible = true;  // false when straight behind the core
  double want_c = 0, want_r = 0;  // predicted pixel position (image coordinates)
  int pixels = 0;              // pixels at least half bright in this marker's colour
  double got_c = 0, got_r = 0; // brightness-weighted centroid (pixel centres at +0.5)
  bool ok = false;             // position within tolerance, or hidden as predicted
};

struct ViewCheck {
  double azimuth = 0, elevation = 0;  // the view, degrees
  std::vector<MarkerCheck> markers;   // +x, +y, +z
  bool pass = false;                  // every marker ok
  std::string summary() const;        // one line: PASS/FAIL and each marker
};

// Checks an 8-bit premultiplied RGB image (row 0 at the top) of the phantom
// made with `spacing`. tolerance_px: largest allowed centroid error in pixels.
ViewCheck check_phantom_image(const sw::View& view, sw::Vec3 spacing, const std::vector<uint8_t>& rgb8,
                              double tolerance_px = 0.25);

}  // namespace swbench
