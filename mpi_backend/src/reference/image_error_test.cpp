// image_error_test.cpp: the metric on hand-made pixels (over black, clamped, alpha ignored, pooled).
#include "reference/image_error.h"

#include <cmath>
#include <stdexcept>

#include <gtest/gtest.h>

namespace sw {
namespace {

TEST(ImageError, PremultipliedRgbOnTheByteScaleAlphaIgnored) {
  Image a(2, 1), b(2, 1);
  a.pixel(0, 0)[0] = 0.5f;  // one value off by 127.5
  a.pixel(1, 0)[3] = 1.0f;  // alpha differs: no error
  b.pixel(1, 0)[1] = 1.5f;  // clamped to 1: off by 255
  const ImageError e = image_error(a, b);
  EXPECT_DOUBLE_EQ(e.values, 6);
  EXPECT_DOUBLE_EQ(e.squared, 127.5 * 127.5 + 255.0 * 255.0);
  EXPECT_DOUBLE_EQ(e.max_abs, 255);
  EXPECT_DOUBLE_EQ(e.bias(), (127.5 - 255) / 6);
  EXPECT_DOUBLE_EQ(e.rmse(), std::sqrt(e.squared / 6));
}

TEST(ImageError, ViewsPoolBySumsAndSizesMustMatch) {
  Image a(1, 1), b(1, 1), c(3, 1);
  a.pixel(0, 0)[2] = 1.0f;
  ImageError pooled = image_error(a, b);
  pooled.add(image_error(b, b));
  EXPECT_DOUBLE_EQ(pooled.mse(), 255.0 * 255.0 / 6);
  EXPECT_THROW(image_error(a, c), std::invalid_argument);
}

}  // namespace
}  // namespace sw
