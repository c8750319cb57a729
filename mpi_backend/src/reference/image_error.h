// image_error.h: the error metric of docs/quality.md: premultiplied RGB over black, 0..255, unrounded.
//
// Images are compared as shown on a black background: each premultiplied colour value clamped
// to [0, 1] and scaled to 0..255, alpha ignored. Sums are kept (not means), so that errors of
// several views pool by adding them.
#pragma once

#include "render/image.h"

namespace sw {

// ImageError Definition: squared-error sums of premultiplied RGB, 0..255 scale.
struct ImageError {
  double squared = 0;   // sum of squared differences
  double values = 0;    // colour values compared (3 per pixel)
  double max_abs = 0;   // largest |difference|
  double signed_sum = 0;  // sum of (image - reference): the bias

  // Adds the differences of `image` from `reference` (same size; throws std::invalid_argument otherwise).
  void add(const Image& image, const Image& reference);
  void add(const ImageError& other);
  double mse() const { return values > 0 ? squared / values : 0; }
  double rmse() const;
  double bias() const { return values > 0 ? signed_sum / values : 0; }
};

ImageError image_error(const Image& image, const Image& reference);

}  // namespace sw
