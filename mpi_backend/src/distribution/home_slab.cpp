// home_slab.cpp: partial reads of volume files and classification of one slab.
#include "distribution/home_slab.h"

#include "io/volume_io.h"

#include <signal.h>
#include <zlib.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <regex>

namespace sw {

namespace fs = std::filesystem;

SlabRange home_slab(int nz, int ranks, int rank) {
  SlabRange r;
  r.z_begin = static_cast<int>(int64_t(rank) * nz / ranks);
  r.z_end = static_cast<int>(int64_t(rank + 1) * nz / ranks);
  return r;
}

int home_owner(int nz, int ranks, int z) {
  // Inverse of home_slab: the largest r with floor(r*nz/P) <= z.
  int r = static_cast<int>((int64_t(z) * ranks + ranks - 1) / nz);
  while (r > 0 && home_slab(nz, ranks, r).z_begin > z) --r;
  while (r + 1 < ranks && home_slab(nz, ranks, r + 1).z_begin <= z) ++r;
  return r;
}

std::string cache_entry_of(const std::string& file) {
  // NAME-SIZE-MTIME.raw: SIZE and MTIME are digits (a name may hold '-' and digits itself).
  static const std::regex entry_re("^(.+)-[0-9]+--?[0-9]+\\.raw(\\.tmp[0-9]+)?$");
  std::smatch m;
  return std::regex_match(file, m, entry_re) ? m[1].str() : std::string();
}

namespace {

// Whether the process that writes temporary FILE (ENTRY.tmp<pid><4 digits>) still runs.
bool writer_alive(const std::string& file) {
  const size_t at = file.rfind(".tmp");
  if (at == std::string::npos || file.size() <= at + 4 + 4) return false;
  const long pid = std::strtol(file.substr(at + 4, file.size() - at - 4 - 4).c_str(), nullptr, 10);
  return pid > 0 && (::kill(pid_t(pid), 0) == 0 || errno == EPERM);
}

}  // namespace

std::string raw_payload_path(const VolumeFileInfo& info, const std::string& cache_dir, size_t* offset) {
  if (!info.gzip) {
    *offset = info.header_bytes;
    return info.path;
  }
  *offset = 0;
  std::error_code ec;
  auto size = fs::file_size(info.path, ec);
  auto mtime = fs::last_write_time(info.path, ec).time_since_epoch().count();
  fs::create_directories(cache_dir, ec);
  fs::path cached = fs::path(cache_dir) / (info.name + "-" + std::to_string(size) + "-" + std::to_string(mtime) + ".raw");
  const size_t expected = size_t(info.dims[0]) * info.dims[1] * info.dims[2] * scalar_size(info.dtype);
  if (fs::is_regular_file(cached, ec) && fs::file_size(cached, ec) == expected) return cached.string();
  // The cache holds one entry per data set: older versions of this one (another size or
  // mtime, e.g. a data set deleted and uploaded again) are removed before a new one is written.
  // A temporary of this same version may be another live writer's, still being filled (two
  // pools, ctest's parallel test processes, the error estimate's thread beside the engine): it
  // stays; each writer renames its own complete copy over the entry, and the last one wins whole.
  const std::string same_version = cached.filename().string();
  for (const auto& entry : fs::directory_iterator(cache_dir, ec)) {
    const std::string file = entry.path().filename().string();
    if (cache_entry_of(file) != info.name || file == same_version) continue;
    if (file.rfind(same_version, 0) == 0 && writer_alive(file)) continue;
    fs::remove(entry.path(), ec);
  }
  // Decompress once, streaming (never the whole payload in memory).
  gzFile in = gzopen(info.path.c_str(), "rb");
  if (!in) throw VolumeError(info.path + ": cannot open gzip payload");
  if (info.header_bytes) gzseek(in, static_cast<z_off_t>(info.header_bytes), SEEK_SET);
  static std::atomic<unsigned> writers{0};  // threads of one process need their own temporaries too
  fs::path tmp = cached;
  tmp += ".tmp" + std::to_string(::getpid()) + std::to_string(1000 + writers.fetch_add(1) % 9000);
  std::ofstream out(tmp, std::ios::binary);
  std::vector<char> buf(1 << 20);
  size_t total = 0;
  int n;
  while (out && total < expected &&
         (n = gzread(in, buf.data(), static_cast<unsigned>(std::min(buf.size(), expected - total)))) > 0) {
    out.write(buf.data(), n);
    total += n;
  }
  gzclose(in);
  out.close();
  if (!out) {  // a full disk: no partial entry is left, the next load decompresses again
    const int err = errno;
    fs::remove(tmp, ec);
    throw VolumeError("cannot write the decompressed payload of data set '" + info.name + "' (" +
                      std::to_string(expected) + " bytes) to the cache folder: " + std::strerror(err) +
                      " (swpool --cache-dir; free space there)");
  }
  if (total != expected) {
    fs::remove(tmp, ec);
    throw VolumeError(info.path + ": gzip payload is truncated: " + std::to_string(total) + " of " +
                      std::to_string(expected) + " bytes");
  }
  fs::rename(tmp, cached, ec);  // atomic: a reader sees the old complete entry or the new one
  if (ec) {
    const std::string why = ec.message();
    fs::remove(tmp, ec);
    throw VolumeError("cannot store the decompressed payload of data set '" + info.name +
                      "' in the cache folder: " + why + " (swpool --cache-dir)");
  }
  return cached.string();
}

Volume read_slab(const VolumeFileInfo& info, const std::string& raw_path, size_t offset, int z_begin, int z_end) {
  const size_t slice_bytes = size_t(info.dims[0]) * info.dims[1] * scalar_size(info.dtype);
  const int depth = std::max(0, z_end - z_begin);
  std::vector<unsigned char> bytes(slice_bytes * depth);
  std::ifstream f(raw_path, std::ios::binary);
  if (!f) throw VolumeError(raw_path + ": cannot open for reading");
  f.seekg(static_cast<std::streamoff>(offset + slice_bytes * z_begin));
  f.read(reinterpret_cast<char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  if (static_cast<size_t>(f.gcount()) != bytes.size())
    throw VolumeError(raw_path + ": payload is truncated: slices " + std::to_string(z_begin) + ".." +
                      std::to_string(z_end) + " need bytes up to " + std::to_string(offset + slice_bytes * z_end));
  VolumeFileInfo part = info;  // the same layout, `depth` slices deep
  part.dims[2] = depth;
  try {
    return volume_from_bytes(part, bytes);
  } catch (const VolumeError& e) {
    // volume_from_bytes names slab-local z; say where the slab starts.
    throw VolumeError(std::string(e.what()) + " (slab starting at z=" + std::to_string(z_begin) + ")");
  }
}

HomeSlab classify_slab(Volume values, int values_z0, std::array<int, 3> dims, SlabRange range,
                       const ClassQuantizer& q) {
  HomeSlab h;
  h.range = range;
  h.dims = dims;
  h.values = std::move(values);
  h.values_z0 = values_z0;
  reclassify_slab(h, q);
  h.normals = compute_normals_slab(h.values, values_z0, dims[2], range.z_begin, range.z_end);
  return h;
}

void reclassify_slab(HomeSlab& h, const ClassQuantizer& q) {
  if (h.range.size() == 0) return;
  h.classes = quantize_slab(h.values, h.values_z0, h.dims[2], h.range.z_begin, h.range.z_end, q);
}

void build_axis_orders(HomeSlab& h) {
  const int nx = h.dims[0], ny = h.dims[1], nzs = h.range.size();
  const size_t n = size_t(nx) * ny * nzs;
  h.order[0].resize(n);
  h.order[1].resize(n);
  uint32_t* ox = h.order[0].data();
  uint32_t* oy = h.order[1].data();
  constexpr int T = 32;  // tiles of the (x, y) plane keep reads and writes within a few cache lines
  for (int z = 0; z < nzs; ++z)
    for (int y0 = 0; y0 < ny; y0 += T)
      for (int x0 = 0; x0 < nx; x0 += T)
        for (int y = y0; y < std::min(ny, y0 + T); ++y) {
          const size_t row = (size_t(z) * ny + y) * nx;
          for (int x = x0; x < std::min(nx, x0 + T); ++x) {
            const uint32_t rec = uint32_t(h.classes[row + x]) | (uint32_t(h.normals[row + x]) << 16);
            ox[(size_t(x) * nzs + z) * ny + y] = rec;
            oy[(size_t(y) * nx + x) * nzs + z] = rec;
          }
        }
}

}  // namespace sw
