// intermediate_image.h: the sheared-space (u, v) image that slices composite into.
//
// Float, premultiplied; `channels` is 2 (grey: L, A) or 4 (R, G, B, A), alpha
// last. It may be a window [u0, u0+width) x [v0, v0+height) of the full
// intermediate image (a rank's part); coordinates passed in are global.
//
// Opaque-pixel skipping (Lacroute & Levoy sec. 4.2): each row keeps links
// next_open[u] to the next pixel at or after u that is not yet opaque; a pixel
// that turns opaque links to u+1, and lookups compress the path, so runs of
// opaque pixels are jumped in near-constant time.
#pragma once

#include <cstdint>
#include <vector>

namespace sw {

// IntermediateImage Definition
struct IntermediateImage {
  int u0 = 0, v0 = 0;                  // global coordinates of pixel (0, 0)
  int width = 0, height = 0;           // window size in pixels
  int channels = 4;                    // 2 (grey) or 4 (rgb), alpha last
  std::vector<float> pixels;           // width*height*channels, premultiplied
  std::vector<int32_t> next_open;      // per row width+1 links (local u), last is the sentinel

  void reset(int u0_, int v0_, int w, int h, int ch) {
    u0 = u0_;
    v0 = v0_;
    width = w;
    height = h;
    channels = ch;
    pixels.assign(size_t(w) * h * ch, 0.0f);  // reuses capacity: no allocation per frame once sized
    next_open.resize(size_t(w + 1) * h);
    for (int r = 0; r < h; ++r) {
      int32_t* row = &next_open[size_t(r) * (w + 1)];
      for (int u = 0; u <= w; ++u) row[u] = u;
    }
  }
  float* row(int v_local) { return &pixels[size_t(v_local) * width * channels]; }
  const float* row(int v_local) const { return &pixels[size_t(v_local) * width * channels]; }
  int32_t* links(int v_local) { return &next_open[size_t(v_local) * (width + 1)]; }
};

// First non-opaque pixel at or after u in a row's links, with path halving.
inline int32_t find_open(int32_t* links, int32_t u) {
  while (links[u] != u) {
    links[u] = links[links[u]];
    u = links[u];
  }
  return u;
}

}  // namespace sw
