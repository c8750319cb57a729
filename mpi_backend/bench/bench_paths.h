// bench_paths.h: where the benchmarks find the repository (data/, results/) wherever they are run from.
#pragma once

#include <filesystem>
#include <system_error>
#include <vector>

namespace sw::bench {

// The repository root: the first directory, walking up from the executable
// and then from the working directory, that holds mpi_backend/CMakeLists.txt.
inline std::filesystem::path repo_root() {
  namespace fs = std::filesystem;
  std::vector<fs::path> starts;
  std::error_code ec;
  fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) starts.push_back(exe.parent_path());
  starts.push_back(fs::current_path());
  for (fs::path p : starts)
    for (; !p.empty(); p = p.parent_path()) {
      if (fs::exists(p / "mpi_backend" / "CMakeLists.txt")) return p;
      if (p == p.root_path()) break;
    }
  return fs::current_path();
}

}  // namespace sw::bench
