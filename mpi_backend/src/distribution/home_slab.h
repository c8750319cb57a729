// home_slab.h: each rank's permanent share of a data set: a contiguous z-slab read straight from the file.
//
// Distributed memory: no rank ever reads or holds the whole volume. A rank
// reads slices [z_begin - 1, z_end + 1) (the halo feeds the gradient), turns
// them into class indices and normal codes for [z_begin, z_end), and keeps
// those. Modules for a view are then assembled from the home slabs by an
// exchange (module_store.h). A gzip data set is decompressed once into a
// cache file so every rank can seek into it.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "render/classification.h"
#include "io/volume_io.h"

namespace sw {

struct SlabRange {
  int z_begin = 0, z_end = 0;  // slices [z_begin, z_end)
  bool contains(int z) const { return z >= z_begin && z < z_end; }
  int size() const { return z_end > z_begin ? z_end - z_begin : 0; }
};

// Balanced contiguous split of nz slices over `ranks`: rank r gets
// [floor(r*nz/P), floor((r+1)*nz/P)). Ranks beyond nz get empty slabs.
SlabRange home_slab(int nz, int ranks, int rank);
// Rank whose home slab holds slice z.
int home_owner(int nz, int ranks, int z);

// Path and header offset of an uncompressed copy of the payload: the file
// itself when it is raw, else DIR/<name>-<size>-<mtime>.raw, decompressed
// once (written to a temporary name and renamed, so concurrent readers never
// see a partial file). Returns the path; *offset gets the payload's byte offset.
// A full disk leaves no partial file and throws VolumeError naming the data set and
// the reason; older entries of the same data set are removed first (one entry per name).
std::string raw_payload_path(const VolumeFileInfo& info, const std::string& cache_dir, size_t* offset);
// The data set name of a cache file name (NAME-SIZE-MTIME.raw, or its temporary), or "".
std::string cache_entry_of(const std::string& file);

// Reads slices [z_begin, z_end) as float voxels (a Volume of that depth;
// value_range of those slices). Throws VolumeError for NaN/Inf (naming the
// global voxel) or a short file.
Volume read_slab(const VolumeFileInfo& info, const std::string& raw_path, size_t offset, int z_begin, int z_end);

// HomeSlab Definition: a rank's classified share, x fastest, z in [range).
struct HomeSlab {
  SlabRange range;                 // global slices held
  std::array<int, 3> dims{0, 0, 0};// global volume dims
  std::vector<uint16_t> classes;   // class index per voxel of the slab
  std::vector<uint16_t> normals;   // normal code per voxel of the slab
  // The scalar values of the slab with its halo slices, from slice values_z0: classes
  // placed for a transfer function (render/classification.h) or with gradient
  // opacity are computed again from them when the TF changes.
  Volume values;
  int values_z0 = 0;
  // Distributed residency: the slab's records (class | normal << 16) in the x and y
  // principal-axis orders (replica.h's layout restricted to the slab's z range), so
  // that a module's lines along i are contiguous whatever the view: packing lines
  // along y or z out of the x-fastest arrays strode through memory voxel by voxel.
  std::array<std::vector<uint32_t>, 2> order;  // [0]: (x, z, y), y fastest; [1]: (y, x, z), z fastest

  size_t index(int x, int y, int z) const {
    return (size_t(z - range.z_begin) * dims[1] + y) * dims[0] + x;
  }
  // Record of voxel (x, y, z) in the order of principal axis k (0 or 1); the next
  // voxels along that order's i axis follow it.
  const uint32_t* record(int axis_k, int x, int y, int z) const {
    const size_t nzs = range.size(), zl = z - range.z_begin;
    if (axis_k == 0) return order[0].data() + (size_t(x) * nzs + zl) * dims[1] + y;
    return order[1].data() + (size_t(y) * dims[0] + x) * nzs + zl;
  }
  bool has_orders() const { return !order[0].empty() || range.size() == 0; }
  size_t bytes() const {
    return (classes.size() + normals.size()) * sizeof(uint16_t) + (order[0].size() + order[1].size()) * sizeof(uint32_t) +
           values.data.size() * sizeof(float);
  }
};

// Builds home.order (distributed residency).
void build_axis_orders(HomeSlab& home);

// Classes and normals of `range` from `values`, which holds slices
// [values_z0, values_z0 + values.dims[2]) (the range plus its halo); the slab keeps the values.
HomeSlab classify_slab(Volume values, int values_z0, std::array<int, 3> dims, SlabRange range,
                       const ClassQuantizer& q);
// The classes again, from the values kept, for another quantizer.
void reclassify_slab(HomeSlab& home, const ClassQuantizer& q);

}  // namespace sw
