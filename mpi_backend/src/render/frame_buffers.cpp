// frame_buffers.cpp: a small mutex-guarded free list of reply-image buffers.
#include "render/frame_buffers.h"

#include <mutex>

namespace sw {

namespace {

// Frames in flight at once: the one being rendered, the one ZeroMQ is sending, and
// one a slow reader holds; more than this are not worth keeping.
constexpr size_t kKept = 4;

std::mutex& lock() {
  static std::mutex m;
  return m;
}

std::vector<std::vector<uint8_t>>& kept() {
  static std::vector<std::vector<uint8_t>> k;
  return k;
}

}  // namespace

std::vector<uint8_t> take_frame_buffer(size_t bytes) {
  std::vector<uint8_t> out;
  {
    std::lock_guard<std::mutex> g(lock());
    auto& k = kept();
    for (size_t n = 0; n < k.size(); ++n) {
      if (k[n].capacity() < bytes) continue;
      out = std::move(k[n]);
      k.erase(k.begin() + static_cast<long>(n));
      break;
    }
  }
  out.resize(bytes);  // a recycled buffer of the same frame size keeps its bytes untouched
  return out;
}

void give_back_frame_buffer(std::vector<uint8_t>&& buffer) {
  if (buffer.capacity() == 0) return;
  std::lock_guard<std::mutex> g(lock());
  auto& k = kept();
  if (k.size() < kKept) {
    k.push_back(std::move(buffer));
    return;
  }
  // Full: a bigger buffer replaces the smallest (encoded PNG or JPEG frames come back
  // too, and must not crowd out the raw frames' buffers).
  size_t smallest = 0;
  for (size_t n = 1; n < k.size(); ++n)
    if (k[n].capacity() < k[smallest].capacity()) smallest = n;
  if (k[smallest].capacity() < buffer.capacity()) k[smallest] = std::move(buffer);
}

}  // namespace sw
