// image_error.cpp: squared-error sums over the colour channels.
#include "reference/image_error.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace sw {

void ImageError::add(const Image& image, const Image& reference) {
  if (image.width != reference.width || image.height != reference.height)
    throw std::invalid_argument("image_error: " + std::to_string(image.width) + "x" + std::to_string(image.height) +
                                " image against a " + std::to_string(reference.width) + "x" +
                                std::to_string(reference.height) + " reference");
  for (size_t p = 0; p < reference.rgba.size(); p += 4)
    for (size_t c = p; c < p + 3; ++c) {
      const double d = 255.0 * (std::clamp(image.rgba[c], 0.0f, 1.0f) - std::clamp(reference.rgba[c], 0.0f, 1.0f));
      squared += d * d;
      signed_sum += d;
      max_abs = std::max(max_abs, std::fabs(d));
    }
  values += 3.0 * double(reference.rgba.size() / 4);
}

void ImageError::add(const ImageError& o) {
  squared += o.squared;
  values += o.values;
  max_abs = std::max(max_abs, o.max_abs);
  signed_sum += o.signed_sum;
}

double ImageError::rmse() const { return std::sqrt(mse()); }

ImageError image_error(const Image& image, const Image& reference) {
  ImageError e;
  e.add(image, reference);
  return e;
}

}  // namespace sw
