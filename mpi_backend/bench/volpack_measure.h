// volpack_measure.h: what bench_volpack measures besides time: memory in a child process, image difference.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "render/image.h"

namespace swbench {

// Median of a non-empty list (the mean of the middle two for an even count).
double median(std::vector<double> v);

// Memory Measurement
//
// `work` runs in a fork()ed child, which starts with the parent's pages (the
// loaded volume among them) already resident. The child first returns the
// heap memory the parent had freed (malloc_trim) and resets its high-water
// mark; growth is then measured against its VmRSS, from /proc/self/status:
//   peak     = VmHWM after work  - VmRSS at start  (temporaries included)
//   retained = VmRSS after work  - VmRSS at start  (what stays resident once
//              freed heap memory is returned, malloc_trim)
// "after work" is while the object `work` returns is still alive (the
// renderer, say); it is destroyed only after the reading.
struct ChildMemory {
  bool ok = false;              // the child ran `work` to the end
  std::string error;            // why not, when !ok
  long rss_start_kb = 0;        // VmRSS when the child started
  long hwm_kb = 0;              // VmHWM after work
  long rss_end_kb = 0;          // VmRSS after work
  std::vector<double> values;   // numbers `work` reported back (at most 16)

  long peak_bytes() const { return (hwm_kb - rss_start_kb) * 1024; }
  long retained_bytes() const { return (rss_end_kb - rss_start_kb) * 1024; }
};

// Runs work(values) in a child; `values` (up to 16 doubles) are sent back.
// The returned handle keeps what is measured alive until the reading.
ChildMemory measure_in_child(const std::function<std::shared_ptr<void>(std::vector<double>& values)>& work);

// Images

// Premultiplied RGB in 8 bits (the image over black), rounded to nearest.
std::vector<uint8_t> premultiplied_rgb8(const sw::Image& img);

// Root-mean-square difference of two same-sized 8-bit RGB images, 0..255 scale.
double rmse_rgb8(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b);

// Writes `left | right`, each over black, as one opaque PNG.
void write_side_by_side(const sw::Image& left, const sw::Image& right, const std::string& path);

}  // namespace swbench
