// volume.h: a scalar volume in memory (io/volume_io.h reads one from a file).
//
// Voxels are float, x fastest, then y, then z (C order [z][y][x]), whatever
// the file's type: the renderer classifies through a table, so the storage
// type only matters at load time. `dtype` and `value_range` are kept because
// the classification table's resolution depends on them (an exact table for
// integer data, see classification.h).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "geom/vec.h"

namespace sw {

enum class ScalarType { u8, u16, i16, f32 };

// Volume Definition
struct Volume {
  std::array<int, 3> dims{0, 0, 0};           // voxels along x, y, z
  Vec3 spacing{1, 1, 1};                      // physical voxel size along x, y, z (mm where known)
  ScalarType dtype = ScalarType::f32;         // type in the file
  std::array<double, 2> value_range{0, 0};    // min and max voxel value actually present
  std::vector<float> data;                    // dims[0]*dims[1]*dims[2] values, x fastest
  std::string name;                           // data set name (file stem)

  size_t voxel_count() const { return size_t(dims[0]) * dims[1] * dims[2]; }
  size_t index(int x, int y, int z) const { return (size_t(z) * dims[1] + y) * dims[0] + x; }
  float at(int x, int y, int z) const { return data[index(x, y, z)]; }
  // Largest physical extent (dims * spacing) over the three axes.
  double max_extent() const;
};

size_t scalar_size(ScalarType t);
const char* scalar_name(ScalarType t);

// Recomputes value_range from data.
void update_value_range(Volume& v);

}  // namespace sw
