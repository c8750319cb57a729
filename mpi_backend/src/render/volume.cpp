// volume.cpp: the in-memory volume's own functions (type sizes and names, extent, value range).
#include "render/volume.h"

#include <algorithm>

namespace sw {

/*
 * scalar_size: bytes per stored value.
 */
size_t scalar_size(ScalarType t) {
  switch (t) {
    case ScalarType::u8: return 1;
    case ScalarType::u16: return 2;
    case ScalarType::i16: return 2;
    case ScalarType::f32: return 4;
  }
  return 0;
}

/*
 * scalar_name: the numpy name of the type, as the sidecars write it.
 */
const char* scalar_name(ScalarType t) {
  switch (t) {
    case ScalarType::u8: return "uint8";
    case ScalarType::u16: return "uint16";
    case ScalarType::i16: return "int16";
    case ScalarType::f32: return "float32";
  }
  return "unknown";
}

/*
 * Volume::max_extent: max over the axes of dims * spacing.
 */
double Volume::max_extent() const {
  double extent = 0;  // largest so far
  for (int a = 0; a < 3; ++a) extent = std::max(extent, dims[a] * spacing[a]);
  return extent;
}

/*
 * update_value_range: min and max of data, {0, 0} for an empty volume.
 */
void update_value_range(Volume& v) {
  if (v.data.empty()) {
    v.value_range = {0, 0};
    return;
  }
  auto [lo, hi] = std::minmax_element(v.data.begin(), v.data.end());  // extreme voxels
  v.value_range = {double(*lo), double(*hi)};
}

}  // namespace sw
