// volume_io.h: a volume file's description and the readers that check and load it.
#pragma once

#include <cstddef>
#include <stdexcept>
#include <string>
#include <vector>

#include "render/volume.h"

namespace sw {

// An input file that cannot be rendered: the message names the file and the problem.
struct VolumeError : std::runtime_error {
  using std::runtime_error::runtime_error;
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

}  // namespace sw
