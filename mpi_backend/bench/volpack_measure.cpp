// volpack_measure.cpp: median, child-process memory, RMSE and the side-by-side PNG.
#include "volpack_measure.h"

#include <malloc.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <stdexcept>

#include "io/image_io.h"

namespace swbench {

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

namespace {

// One "Key:   123 kB" line of /proc/self/status, in kB (-1 if absent).
long status_kb(const char* key) {
  std::ifstream in("/proc/self/status");
  std::string line;
  const size_t klen = std::strlen(key);
  while (std::getline(in, line))
    if (line.compare(0, klen, key) == 0 && line.size() > klen && line[klen] == ':')
      return std::strtol(line.c_str() + klen + 1, nullptr, 10);
  return -1;
}

// What the child writes to the pipe.
struct ChildReport {
  int ok;                 // 1 when work finished
  long rss_start_kb;      // VmRSS at start
  long hwm_kb;            // VmHWM at end
  long rss_end_kb;        // VmRSS at end
  int nvalues;            // used entries of values
  double values[16];      // numbers from work
  char error[256];        // exception text when !ok
};

}  // namespace

ChildMemory measure_in_child(const std::function<std::shared_ptr<void>(std::vector<double>&)>& work) {
  ChildMemory out;
  int fds[2];
  if (pipe(fds) != 0) {
    out.error = "pipe failed";
    return out;
  }
  std::fflush(stdout);
  std::fflush(stderr);
  pid_t pid = fork();
  if (pid < 0) {
    close(fds[0]);
    close(fds[1]);
    out.error = "fork failed";
    return out;
  }
  if (pid == 0) {  // child: run, report, leave without running the parent's atexit handlers
    close(fds[0]);
    ChildReport rep{};
    // Memory the parent freed but malloc kept would be reused unseen:
    // return it to the system, then restart the high-water mark from here
    // ("5" to clear_refs resets VmHWM, Linux >= 4.0).
    malloc_trim(0);
    if (std::FILE* f = std::fopen("/proc/self/clear_refs", "w")) {
      std::fputs("5", f);
      std::fclose(f);
    }
    rep.rss_start_kb = status_kb("VmRSS");
    try {
      std::vector<double> values;
      std::shared_ptr<void> keep = work(values);  // measured while alive
      rep.hwm_kb = status_kb("VmHWM");
      malloc_trim(0);  // temporaries already freed are not retained
      rep.rss_end_kb = status_kb("VmRSS");
      rep.nvalues = static_cast<int>(std::min<size_t>(values.size(), 16));
      for (int i = 0; i < rep.nvalues; ++i) rep.values[i] = values[i];
      rep.ok = 1;
    } catch (const std::exception& e) {
      std::snprintf(rep.error, sizeof rep.error, "%s", e.what());
    }
    ssize_t wrote = write(fds[1], &rep, sizeof rep);
    close(fds[1]);
    _exit(wrote == static_cast<ssize_t>(sizeof rep) ? 0 : 1);
  }
  close(fds[1]);
  ChildReport rep{};
  size_t got = 0;  // bytes of rep read so far
  while (got < sizeof rep) {
    ssize_t n = read(fds[0], reinterpret_cast<char*>(&rep) + got, sizeof rep - got);
    if (n <= 0) break;
    got += static_cast<size_t>(n);
  }
  close(fds[0]);
  int status = 0;
  waitpid(pid, &status, 0);
  if (got != sizeof rep) {
    out.error = "child died before reporting (status " + std::to_string(status) + ")";
    return out;
  }
  out.ok = rep.ok == 1;
  out.error = rep.error;
  out.rss_start_kb = rep.rss_start_kb;
  out.hwm_kb = rep.hwm_kb;
  out.rss_end_kb = rep.rss_end_kb;
  out.values.assign(rep.values, rep.values + rep.nvalues);
  return out;
}

std::vector<uint8_t> premultiplied_rgb8(const sw::Image& img) {
  const size_t n = size_t(img.width) * img.height;
  std::vector<uint8_t> out(n * 3);
  for (size_t p = 0; p < n; ++p)
    for (int k = 0; k < 3; ++k) {
      float v = std::clamp(img.rgba[p * 4 + k], 0.0f, 1.0f);
      out[p * 3 + k] = static_cast<uint8_t>(std::lround(v * 255.0f));
    }
  return out;
}

double rmse_rgb8(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b) {
  if (a.size() != b.size() || a.empty()) throw std::invalid_argument("rmse_rgb8: images differ in size");
  double sum = 0;  // squared differences
  for (size_t i = 0; i < a.size(); ++i) {
    double d = double(a[i]) - double(b[i]);
    sum += d * d;
  }
  return std::sqrt(sum / a.size());
}

void write_side_by_side(const sw::Image& left, const sw::Image& right, const std::string& path) {
  const int h = std::max(left.height, right.height);
  sw::Image both(left.width + right.width, h);
  auto paste = [&both](const sw::Image& src, int c0) {
    for (int r = 0; r < src.height; ++r)
      for (int c = 0; c < src.width; ++c) std::copy_n(src.pixel(c, r), 4, both.pixel(c0 + c, r));
  };
  paste(left, 0);
  paste(right, left.width);
  sw::composite_over_background(both, {0, 0, 0});  // opaque: what the eye sees over black
  std::filesystem::path p(path);
  if (p.has_parent_path()) std::filesystem::create_directories(p.parent_path());
  sw::write_image(both, path);
}

}  // namespace swbench
