// volume.h: a scalar volume in memory and its on-disk description.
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
#include <stdexcept>
#include <string>
#include <vector>

#include "geom/vec.h"

namespace sw {

// An input file that cannot be rendered: the message names the file and the problem.
struct VolumeError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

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

// Metadata of a volume file (a JSON sidecar or an NRRD header), readable
// without touching the voxels, so a rank can read just its part of a file.
struct VolumeFileInfo {
  std::string path;                         // file holding the voxels
  std::array<int, 3> dims{0, 0, 0};         // voxels along x, y, z
  Vec3 spacing{1, 1, 1};                    // physical voxel size
  ScalarType dtype = ScalarType::f32;       // stored type
  bool little_endian = true;                // byte order of the stored values
  bool gzip = false;                        // payload is a gzip stream
  size_t header_bytes = 0;                  // bytes to skip before the payload (NRRD attached header)
  std::string name;                         // data set name
};

// Size limits of a loadable volume, checked by read_volume_info and volume_from_bytes.
constexpr int max_volume_axis = 8192;                  // voxels along any one axis
constexpr size_t max_volume_voxels = size_t(1) << 31;  // voxels in total (2^31)

size_t scalar_size(ScalarType t);
const char* scalar_name(ScalarType t);

// Reads a JSON sidecar (as in ../shared/data) or an NRRD header (.nrrd, .nhdr).
VolumeFileInfo read_volume_info(const std::string& path);

// Loads the whole volume; throws VolumeError naming the problem for NaN/Inf
// voxels, zero or mismatched dims, a truncated or oversized payload, an
// unknown dtype or encoding.
Volume load_volume(const std::string& path);

// Converts a raw byte payload (already decompressed) to a float volume,
// checking size and finiteness. Used by load_volume and by the pool's
// per-rank partial reads.
Volume volume_from_bytes(const VolumeFileInfo& info, const std::vector<unsigned char>& bytes);

// Recomputes value_range from data.
void update_value_range(Volume& v);

}  // namespace sw
