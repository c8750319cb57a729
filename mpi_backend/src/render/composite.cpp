// composite.cpp: the slice-compositing loop (the renderer's hot loop).
//
// Variants by voxel record (shaded or not) and channel count (grey 2, colour
// 4) are one template, instantiated four times; nothing is copy-pasted.
#include "render/composite.h"

#include <algorithm>
#include <climits>
#include <cmath>

namespace sw {

namespace {

// Premultiplied, corrected sample of one voxel record: C floats, alpha last.
template <class Voxel, int C>
struct VoxelFetch;

template <int C>
struct VoxelFetch<VoxelUnshaded, C> {
  const float* table;  // per class: C floats
  explicit VoxelFetch(const FrameTables& t) : table(C == 2 ? t.grey.data() : t.rgba.data()) {}
  inline void operator()(const VoxelUnshaded& v, float* out) const {
    const float* e = table + size_t(v.cls) * C;
    for (int c = 0; c < C; ++c) out[c] = e[c];
  }
};

template <int C>
struct VoxelFetch<VoxelShaded, C> {
  const float* table;  // per class: C floats
  const float* shade;  // per normal: {diffuse factor, specular term}
  explicit VoxelFetch(const FrameTables& t) : table(C == 2 ? t.grey.data() : t.rgba.data()), shade(t.shade.data()) {}
  inline void operator()(const VoxelShaded& v, float* out) const {
    const float* e = table + size_t(v.cls) * C;
    const float* s = shade + size_t(v.normal) * 2;
    const float a = e[C - 1];
    // shaded colour = colour * alpha * diffuse + alpha * specular (premultiplied)
    for (int c = 0; c < C - 1; ++c) out[c] = e[c] * s[0] + a * s[1];
    out[C - 1] = a;
  }
};

// Reads voxels of one RLE line at non-decreasing i; transparent reads as 0.
template <class Voxel, int C>
struct LineReader {
  const Run* run = nullptr;     // current run
  const Run* end = nullptr;     // one past the line's last run
  const Voxel* voxels = nullptr;
  int last_i = INT_MIN;         // index of the last read
  float last[C] = {};           // its value

  inline void read(const VoxelFetch<Voxel, C>& fetch, int i, float* out) {
    while (run < end && run->end <= i) ++run;
    if (run == end || i < run->begin) {
      for (int c = 0; c < C; ++c) out[c] = 0.0f;
    } else {
      fetch(voxels[run->data + (i - run->begin)], out);
    }
  }
  // Values at i-1 (left) and i (right); reuses the previous read when i advanced by one.
  inline void pair(const VoxelFetch<Voxel, C>& fetch, int i, float* left, float* right) {
    if (last_i == i - 1) {
      for (int c = 0; c < C; ++c) left[c] = last[c];
    } else {
      read(fetch, i - 1, left);
    }
    read(fetch, i, right);
    for (int c = 0; c < C; ++c) last[c] = right[c];
    last_i = i;
  }
};

// A span [begin, end) of intermediate pixels that some run touches.
struct Span {
  int begin, end;
};

// Appends the u-spans touched by a line's runs: run [b, e) reaches u in
// [b + io, e + io + reach) where reach = 1 when fu > 0 (voxel i also feeds u = i+io+1).
inline void line_spans(const Run* r, const Run* end, int io, int reach, int lo, int hi, Span* out, int* n) {
  for (; r < end; ++r) {
    int b = std::max(r->begin + io, lo), e = std::min(r->end + io + reach, hi);
    if (b < e) out[(*n)++] = {b, e};
  }
}

template <class Voxel, int C>
void composite_impl(const RleVolume<Voxel>& rle, const ViewFactorization& f, const FrameTables& tables, float ert,
                    int k_begin, int k_end, IntermediateImage& img, CompositeStats* stats) {
  const VoxelFetch<Voxel, C> fetch(tables);
  const int u_lo = img.u0, u_hi = img.u0 + img.width;  // window, global u
  const int v_lo = img.v0, v_hi = img.v0 + img.height;
  uint64_t composited = 0, skipped = 0;
  // Scratch for the merged spans of two lines; sized once per call.
  std::vector<Span> spans;
  size_t max_runs_per_line = 0;
  for (size_t l = 0; l + 1 < rle.line_runs.size(); ++l)
    max_runs_per_line = std::max<size_t>(max_runs_per_line, rle.line_runs[l + 1] - rle.line_runs[l]);
  spans.resize(2 * max_runs_per_line + 2);

  k_begin = std::max(k_begin, rle.k_begin);
  k_end = std::min(k_end, rle.k_end);
  for (int n = 0; n < f.nk; ++n) {
    const int k = f.slice_at(n);  // front to back
    if (k < k_begin || k >= k_end) continue;
    const double ou = f.offset_u(k), ov = f.offset_v(k);
    const int io = static_cast<int>(std::floor(ou)), jo = static_cast<int>(std::floor(ov));
    const float fu = static_cast<float>(ou - io), fv = static_cast<float>(ov - jo);
    const int reach = fu > 0 ? 1 : 0;
    // Bilinear weights: A = line v-jo-1 (weight fv), B = line v-jo (1-fv); l = i-1, r = i.
    const float w_al = fv * fu, w_ar = fv * (1 - fu), w_bl = (1 - fv) * fu, w_br = (1 - fv) * (1 - fu);
    // Rows this slice reaches: line j feeds v = j + jo (and j + jo + 1 when fv > 0).
    const int row_lo = std::max(v_lo, rle.j_begin + jo);
    const int row_hi = std::min(v_hi, rle.j_end + jo + (fv > 0 ? 1 : 0));
    for (int v = row_lo; v < row_hi; ++v) {
      const int ja = v - jo - 1, jb = v - jo;
      const bool has_a = fv > 0 && rle.has_line(ja, k);
      const bool has_b = rle.has_line(jb, k);
      LineReader<Voxel, C> ra, rb;
      int na = 0, nb = 0;
      if (has_a) {
        size_t li = rle.line_index(ja, k);
        ra.run = rle.runs.data() + rle.line_runs[li];
        ra.end = rle.runs.data() + rle.line_runs[li + 1];
        ra.voxels = rle.voxels.data();
        line_spans(ra.run, ra.end, io, reach, u_lo, u_hi, spans.data(), &na);
      }
      if (has_b) {
        size_t li = rle.line_index(jb, k);
        rb.run = rle.runs.data() + rle.line_runs[li];
        rb.end = rle.runs.data() + rle.line_runs[li + 1];
        rb.voxels = rle.voxels.data();
        line_spans(rb.run, rb.end, io, reach, u_lo, u_hi, spans.data() + na, &nb);
      }
      if (na + nb == 0) continue;
      // Merge the two sorted span lists in place into their union.
      if (na && nb) std::inplace_merge(spans.begin(), spans.begin() + na, spans.begin() + na + nb,
                                       [](const Span& x, const Span& y) { return x.begin < y.begin; });
      float* row = img.row(v - v_lo);
      int32_t* links = img.links(v - v_lo);
      int s = 0;
      const int total = na + nb;
      while (s < total) {
        int b = spans[s].begin, e = spans[s].end;
        while (++s < total && spans[s].begin <= e) e = std::max(e, spans[s].end);
        // Composite pixels [b, e), skipping opaque ones.
        int u = b;
        while (true) {
          int open = find_open(links, u - u_lo) + u_lo;
          skipped += open - u;
          u = open;
          if (u >= e) break;
          const int i = u - io;  // voxel i feeds u with weight (1-fu), voxel i-1 with fu
          float al[C], ar[C], bl[C], br[C];
          if (has_a) ra.pair(fetch, i, al, ar);
          else for (int c = 0; c < C; ++c) al[c] = ar[c] = 0.0f;
          if (has_b) rb.pair(fetch, i, bl, br);
          else for (int c = 0; c < C; ++c) bl[c] = br[c] = 0.0f;
          float sample[C];
          for (int c = 0; c < C; ++c) sample[c] = w_al * al[c] + w_ar * ar[c] + w_bl * bl[c] + w_br * br[c];
          if (sample[C - 1] > 0.0f) {
            float* px = row + size_t(u - u_lo) * C;
            const float t = 1.0f - px[C - 1];  // transmittance so far
            for (int c = 0; c < C; ++c) px[c] += t * sample[c];
            ++composited;
            if (px[C - 1] >= ert) links[u - u_lo] = u - u_lo + 1;  // now opaque: link past it
          }
          ++u;
        }
      }
    }
  }
  if (stats) {
    stats->voxels_composited += composited;
    stats->opaque_skipped += skipped;
  }
}

}  // namespace

template <class Voxel>
void composite_slices(const RleVolume<Voxel>& rle, const ViewFactorization& f, const FrameTables& tables,
                      float ert_threshold, int k_begin, int k_end, IntermediateImage& image, CompositeStats* stats) {
  if (image.channels == 2)
    composite_impl<Voxel, 2>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats);
  else
    composite_impl<Voxel, 4>(rle, f, tables, ert_threshold, k_begin, k_end, image, stats);
}

template void composite_slices(const RleVolume<VoxelUnshaded>&, const ViewFactorization&, const FrameTables&, float,
                               int, int, IntermediateImage&, CompositeStats*);
template void composite_slices(const RleVolume<VoxelShaded>&, const ViewFactorization&, const FrameTables&, float,
                               int, int, IntermediateImage&, CompositeStats*);

}  // namespace sw
