// composite.cpp: the slice-compositing loop (the renderer's hot loop).
//
// Variants by voxel record (shaded or not) and channel count (grey 2, colour
// 4) are one template, instantiated four times; nothing is copy-pasted.
#include "render/composite.h"

#include "render/simd.h"

#include <algorithm>
#include <climits>
#include <cmath>
#include <cstring>
#include <type_traits>

namespace sw {

namespace {

// Premultiplied, corrected sample of one voxel record.
template <class Voxel, int C>
struct VoxelFetch;

template <int C>
struct VoxelFetch<VoxelUnshaded, C> {
  const float* table;  // per class: C floats
  explicit VoxelFetch(const FrameTables& t) : table(C == 2 ? t.grey.data() : t.rgba.data()) {}
  inline sample_t<C> operator()(const VoxelUnshaded& v) const { return load_sample<C>(table + size_t(v.cls) * C); }
};

template <int C>
struct VoxelFetch<VoxelShaded, C> {
  const float* table;  // per class: C floats
  const float* shade;  // per normal: {diffuse factor, specular term}
  explicit VoxelFetch(const FrameTables& t) : table(C == 2 ? t.grey.data() : t.rgba.data()), shade(t.shade.data()) {}
  inline sample_t<C> operator()(const VoxelShaded& v) const {
    const sample_t<C> e = load_sample<C>(table + size_t(v.cls) * C);
    const float* s = shade + size_t(v.normal) * 2;
    // shaded colour = colour * alpha * diffuse + alpha * specular (premultiplied); alpha unchanged
    const float a = e[C - 1];
    if constexpr (C == 4) {
      return e * v4{s[0], s[0], s[0], 1.0f} + v4{s[1], s[1], s[1], 0.0f} * a;
    } else {
      return e * v2{s[0], 1.0f} + v2{s[1] * a, 0.0f};
    }
  }
};

// Reads one RLE line at non-decreasing i. Transparent voxels read as the
// table's transparent class, so the pixel loop needs no branch per voxel:
// between two run boundaries the voxel pointer advances by a fixed stride
// (1 inside a run, 0 on the transparent record outside).
template <class Voxel>
struct LineReader {
  const Run* run = nullptr;     // first run whose end is beyond the last position asked
  const Run* end = nullptr;     // one past the line's last run
  const Voxel* voxels = nullptr;
  const Voxel* transparent = nullptr;  // record that fetches as all zeros

  // Pointer, stride and the first i where they stop being valid, for voxel i.
  inline const Voxel* at(int i, int* stride, int* valid_until) {
    while (run < end && run->end <= i) ++run;
    if (run == end) {
      *stride = 0;
      *valid_until = INT_MAX / 4;  // no more runs (headroom for the + io below)
      return transparent;
    }
    if (i < run->begin) {
      *stride = 0;
      *valid_until = run->begin;
      return transparent;
    }
    *stride = 1;
    *valid_until = run->end;
    return voxels + run->data + (i - run->begin);
  }
};

template <class Voxel>
Voxel transparent_voxel(const FrameTables& t);
template <>
VoxelUnshaded transparent_voxel<VoxelUnshaded>(const FrameTables& t) {
  return {t.transparent_class};
}
template <>
VoxelShaded transparent_voxel<VoxelShaded>(const FrameTables& t) {
  return {t.transparent_class, kNoNormal};
}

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
  const Voxel transparent = transparent_voxel<Voxel>(tables);  // fetches as zeros
  const int u_lo = img.u0, u_hi = img.u0 + img.width;  // window, global u
  const int v_lo = img.v0, v_hi = img.v0 + img.height;
  uint64_t composited = 0, skipped = 0;
  // Scratch for the merged spans of two lines; sized once per call.
  thread_local std::vector<Span> spans;
  spans.resize(2 * size_t(rle.max_line_runs) + 2);  // grows once, then reused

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
      if (!has_a && !has_b) continue;
      float* row = img.row(v - v_lo);
      int32_t* links = img.links(v - v_lo);
      if (find_open(links, 0) >= img.width) {  // the whole row is opaque already
        skipped += img.width;
        continue;
      }
      LineReader<Voxel> ra, rb;
      int na = 0, nb = 0;
      if (has_a) {
        size_t li = rle.line_index(ja, k);
        ra.run = rle.runs.data() + rle.line_runs[li];
        ra.end = rle.runs.data() + rle.line_runs[li + 1];
        line_spans(ra.run, ra.end, io, reach, u_lo, u_hi, spans.data(), &na);
      }
      if (has_b) {
        size_t li = rle.line_index(jb, k);
        rb.run = rle.runs.data() + rle.line_runs[li];
        rb.end = rle.runs.data() + rle.line_runs[li + 1];
        line_spans(rb.run, rb.end, io, reach, u_lo, u_hi, spans.data() + na, &nb);
      }
      if (na + nb == 0) continue;
      ra.voxels = rb.voxels = rle.voxels.data();
      ra.transparent = rb.transparent = &transparent;
      // Union of the two sorted span lists (A at [0, na), B at [na, na+nb)),
      // merged by begin and coalesced as it goes: no allocation, one pass.
      const Span* sa = spans.data();
      const Span* sb = spans.data() + na;
      const Span* const ea = sa + na;
      const Span* const eb = sb + nb;
      while (sa < ea || sb < eb) {
        const Span* take = (sb == eb || (sa < ea && sa->begin <= sb->begin)) ? sa++ : sb++;
        int b = take->begin, e = take->end;
        while (true) {  // absorb every span that starts inside [b, e)
          if (sa < ea && sa->begin <= e) e = std::max(e, (sa++)->end);
          else if (sb < eb && sb->begin <= e) e = std::max(e, (sb++)->end);
          else break;
        }
        // Composite pixels [b, e), skipping opaque ones. Each step reads the
        // voxels i = u - io of both lines; the i-1 values are carried over
        // from the previous step, so every voxel is fetched once per row.
        int u = b;
        while (true) {
          int open = find_open(links, u - u_lo) + u_lo;
          skipped += open - u;
          u = open;
          if (u >= e) break;
          int i = u - io;  // voxel i feeds u with weight (1-fu), voxel i-1 with fu
          int stride_a, stride_b, until_a, until_b, dummy_stride, dummy_until;
          sample_t<C> al = fetch(*ra.at(i - 1, &dummy_stride, &dummy_until));
          sample_t<C> bl = fetch(*rb.at(i - 1, &dummy_stride, &dummy_until));
          const Voxel* pa = ra.at(i, &stride_a, &until_a);
          const Voxel* pb = rb.at(i, &stride_b, &until_b);
          bool restart = false;
          while (true) {
            // Segment [u, seg_end): both line pointers advance by fixed strides.
            const int seg_end = std::min(e, std::min(until_a, until_b) + io);
            for (; u < seg_end; ++u, ++i, pa += stride_a, pb += stride_b) {
              if (links[u - u_lo] != u - u_lo) {
                // Opaque: jump to the next open pixel. Inside the segment the
                // pointers move by stride; the carried i-1 values are re-read
                // (u2-1 >= u lies in the same run or gap, so pa - stride is valid).
                const int u2 = find_open(links, u - u_lo) + u_lo;
                skipped += u2 - u;
                if (u2 >= seg_end) {  // past this segment: set the lines up afresh
                  u = u2;
                  restart = true;
                  break;
                }
                const int d = u2 - u;
                u = u2;
                i += d;
                pa += d * stride_a;
                pb += d * stride_b;
                al = fetch(*(pa - stride_a));
                bl = fetch(*(pb - stride_b));
              }
              const sample_t<C> ar = fetch(*pa), br = fetch(*pb);
              const sample_t<C> sample = w_al * al + w_ar * ar + w_bl * bl + w_br * br;
              al = ar;
              bl = br;
              // Branch-free over: a zero sample leaves the pixel bit-identical
              // (x + 0 = x), and a data-dependent branch here mispredicts on
              // noisy semi-transparent data.
              float* px = row + size_t(u - u_lo) * C;
              sample_t<C> acc = load_sample<C>(px);
              acc += (1.0f - acc[C - 1]) * sample;  // over: I += (1 - I_alpha) S
              store_sample<C>(px, acc);
              composited += sample[C - 1] > 0.0f;
              if (acc[C - 1] >= ert) links[u - u_lo] = u - u_lo + 1;  // now opaque: link past it
            }
            if (restart || u >= e) break;
            // A run boundary: refresh the pointer of the line(s) that crossed it.
            if (i >= until_a) pa = ra.at(i, &stride_a, &until_a);
            if (i >= until_b) pb = rb.at(i, &stride_b, &until_b);
          }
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
