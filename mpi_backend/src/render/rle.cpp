// rle.cpp: building the run-length encoding of a classified volume for one principal axis.
#include "render/rle.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>

namespace sw {

namespace {

template <class Voxel>
Voxel make_voxel(uint16_t cls, uint16_t normal);

template <>
VoxelUnshaded make_voxel<VoxelUnshaded>(uint16_t cls, uint16_t) {
  return {cls};
}
template <>
VoxelShaded make_voxel<VoxelShaded>(uint16_t cls, uint16_t normal) {
  return {cls, normal};
}

}  // namespace

template <class Voxel>
RleVolume<Voxel> encode_rle(const EncodeInput& in, const ReuseLines<Voxel>& reuse) {
  RleVolume<Voxel> r;
  r.axis_k = in.axis_k;
  r.axis_i = (in.axis_k + 1) % 3;
  r.axis_j = (in.axis_k + 2) % 3;
  r.ni = in.dims[r.axis_i];
  r.nj = in.dims[r.axis_j];
  r.nk = in.dims[r.axis_k];
  r.j_begin = std::clamp(in.j_begin, 0, r.nj);
  r.j_end = in.j_end < 0 ? r.nj : std::clamp(in.j_end, r.j_begin, r.nj);
  r.k_begin = std::clamp(in.k_begin, 0, r.nk);
  r.k_end = in.k_end < 0 ? r.nk : std::clamp(in.k_end, r.k_begin, r.nk);

  // Voxel-array strides of the permuted axes.
  size_t stride[3] = {1, size_t(in.dims[0]), size_t(in.dims[0]) * in.dims[1]};
  const size_t si = stride[r.axis_i], sj = stride[r.axis_j], sk = stride[r.axis_k];
  const std::vector<float>& alpha = *in.alpha;
  const float min_opacity = in.min_opacity;
  const uint16_t transparent_cls = static_cast<uint16_t>(alpha.size());  // FrameTables' all-zero class
  // visible_before[c]: classes below c that are not transparent, so that class
  // range [lo, hi] holds a visible class iff visible_before[hi + 1] > visible_before[lo].
  std::vector<uint32_t> visible_before(alpha.size() + 1, 0);
  for (size_t n = 0; n < alpha.size(); ++n) visible_before[n + 1] = visible_before[n] + (alpha[n] > min_opacity);
  // visible[c]: class c is not transparent (a byte per class: the scans below test every
  // voxel of a segment that may hold a visible class, and a float compare per voxel
  // against the threshold reloaded from memory was most of an encoding's time).
  std::vector<uint8_t> visible(alpha.size() + 1, 0);  // + the transparent class, never visible
  for (size_t n = 0; n < alpha.size(); ++n) visible[n] = alpha[n] > min_opacity;
  const uint8_t* const vis = visible.data();
  const bool footprint = in.keep_footprint;
  auto segment_visible = [&](uint32_t minmax) {
    const uint32_t lo = minmax & 0xffff, hi = std::min<uint32_t>(minmax >> 16, uint32_t(alpha.size()) - 1);
    return lo > hi || visible_before[hi + 1] > visible_before[lo];
  };

  // The voxels of line (j, k): from the dense array, or from a module's storage.
  auto line_at = [&](int j, int k) {
    if (in.line_source) return in.line_source(j, k);
    LineData line;
    size_t base = j * sj + k * sk;  // voxel (0, j, k)
    line.cls = in.classes + base;
    line.nrm = in.normals ? in.normals + base : nullptr;
    line.stride = static_cast<ptrdiff_t>(si);
    line.i_begin = 0;
    line.i_end = r.ni;
    return line;
  };
  // keep_footprint: keep[i - i0] marks the voxels of the line within one of a visible
  // voxel of lines j-1, j, j+1 (those the source holds). Each line's visible voxels,
  // widened by one along i, are found once and serve its two neighbours too (three
  // lines in flight, slot j % 3), so a line is read once, not three times.
  struct WidenedLine {
    int j = -1, k = -1, i0 = 0, i1 = 0;  // line (j, k), over voxels [i0, i1)
    std::vector<uint8_t> mask;           // mask[i - i0]: voxel i lies within one of a visible voxel
  };
  WidenedLine widened[3];
  auto widened_line = [&](int jj, int k, int i0, int i1) -> const WidenedLine& {
    WidenedLine& w = widened[jj % 3];
    if (w.j == jj && w.k == k && w.i0 == i0 && w.i1 == i1) return w;
    w.j = jj, w.k = k, w.i0 = i0, w.i1 = i1;
    w.mask.assign(size_t(i1 - i0), 0);
    const LineData l = line_at(jj, k);
    const int a = std::max({i0 - 1, l.i_begin, 0}), b = std::min({i1 + 1, l.i_end, r.ni});
    for (int i = a; i < b; ++i)
      if (alpha[l.cls[i * l.stride]] > min_opacity)
        for (int t = std::max(i - 1, i0); t <= std::min(i + 1, i1 - 1); ++t) w.mask[t - i0] = 1;
    return w;
  };
  std::vector<uint8_t> keep;
  auto mark_footprints = [&](int j, int k, int i0, int i1) {
    keep.assign(size_t(i1 - i0), 0);
    for (int jj = std::max(j - 1, 0); jj <= std::min(j + 1, r.nj - 1); ++jj) {
      const std::vector<uint8_t>& m = widened_line(jj, k, i0, i1).mask;
      for (size_t t = 0; t < keep.size(); ++t) keep[t] |= m[t];
    }
  };

  size_t lines = size_t(r.k_end - r.k_begin) * (r.j_end - r.j_begin);
  r.line_runs.reserve(lines + 1);
  for (int k = r.k_begin; k < r.k_end; ++k) {
    for (int j = r.j_begin; j < r.j_end; ++j) {
      r.line_runs.push_back(static_cast<uint32_t>(r.runs.size()));
      LineData line = line_at(j, k);
      int i0 = std::max(line.i_begin, 0), i1 = std::min(line.i_end, r.ni);
      if (in.line_range) {
        int a = 0, b = r.ni;
        in.line_range(j, k, &a, &b);
        i0 = std::max(i0, a);
        i1 = std::min(i1, b);
      }
      if (in.region && !in.region->everything()) {
        int a = 0, b = 0;
        in.region->line_range(r.axis_k, j, k, &a, &b);
        i0 = std::max(i0, a);
        i1 = std::min(i1, b);
      }
      if (i0 >= i1) continue;
      r.stored_voxels += i1 - i0;
      if (reuse.previous && reuse.previous->has_line(j, k) && reuse.same(j, k)) {
        const RleVolume<Voxel>& p = *reuse.previous;
        const size_t li = p.line_index(j, k);
        for (uint32_t n = p.line_runs[li]; n < p.line_runs[li + 1]; ++n) {
          Run run = p.runs[n];
          const auto first = p.voxels.begin() + run.data;
          run.data = static_cast<uint32_t>(r.voxels.size());
          r.voxels.insert(r.voxels.end(), first, first + (run.end - run.begin));
          r.runs.push_back(run);
        }
        continue;
      }
      const ptrdiff_t st = line.stride;
      if (footprint) {
        mark_footprints(j, k, i0, i1);
        line.segments = nullptr;  // a segment's class range says nothing of its neighbours
      }
      const uint16_t* const cls = line.cls;
      const uint8_t* const kept = footprint ? keep.data() - i0 : nullptr;  // kept[i]: voxel i is kept
      // Transparent voxel i: by its class, or outside every visible footprint.
      auto hidden = [cls, st, vis, kept, footprint](int i) { return footprint ? kept[i] == 0 : vis[cls[i * st]] == 0; };
      int i = i0;
      while (i < i1) {
        // Skip a transparent run: whole segments by their class range, then voxel by voxel.
        while (i < i1) {
          if (line.segments && !segment_visible(line.segments[i >> kSegmentShift])) {
            i = std::min(i1, ((i >> kSegmentShift) + 1) << kSegmentShift);
            continue;
          }
          const int stop = line.segments ? std::min(i1, ((i >> kSegmentShift) + 1) << kSegmentShift) : i1;
          if (footprint) {
            while (i < stop && kept[i] == 0) ++i;
          } else {
            while (i + 4 <= stop && (vis[cls[i * st]] | vis[cls[(i + 1) * st]] | vis[cls[(i + 2) * st]] |
                                     vis[cls[(i + 3) * st]]) == 0)
              i += 4;
            while (i < stop && vis[cls[i * st]] == 0) ++i;
          }
          if (i < stop) break;
        }
        if (i >= i1) break;
        Run run{i, i, static_cast<uint32_t>(r.voxels.size())};
        while (i < i1) {
          const uint16_t c = cls[i * st];
          if (hidden(i)) {
            // A short transparent gap stays inside the run as the table's
            // transparent class (it fetches as zero and blends nothing): a
            // run boundary costs the compositor more than a few zero samples.
            int gap_end = i;
            while (gap_end < i1 && gap_end - i < kRunGapMerge && hidden(gap_end)) ++gap_end;
            if (gap_end >= i1 || gap_end - i >= kRunGapMerge) break;
            for (; i < gap_end; ++i) r.voxels.push_back(make_voxel<Voxel>(transparent_cls, kNoNormal));
            continue;
          }
          r.voxels.push_back(make_voxel<Voxel>(c, line.nrm ? line.nrm[i * st] : kNoNormal));
          ++i;
        }
        run.end = i;
        r.runs.push_back(run);
      }
    }
  }
  r.line_runs.push_back(static_cast<uint32_t>(r.runs.size()));
  for (size_t l = 0; l + 1 < r.line_runs.size(); ++l)
    r.max_line_runs = std::max(r.max_line_runs, r.line_runs[l + 1] - r.line_runs[l]);
  return r;
}

template <class Voxel>
void append_slices(RleVolume<Voxel>& into, const RleSlices<Voxel>& next) {
  if (into.line_runs.empty()) {  // nothing yet: `next` is the start
    into = RleVolume<Voxel>{};
    into.axis_k = next.axis_k, into.axis_i = (next.axis_k + 1) % 3, into.axis_j = (next.axis_k + 2) % 3;
    into.ni = next.ni, into.nj = next.nj, into.nk = next.nk;
    into.j_begin = next.j_begin, into.j_end = next.j_end, into.k_begin = into.k_end = next.k_begin;
    into.line_runs = {0};
  }
  if (next.axis_k != into.axis_k || next.j_begin != into.j_begin || next.j_end != into.j_end ||
      next.k_begin != into.k_end)
    throw std::invalid_argument("append_slices: the slices do not follow on the same lines and axis");
  const uint32_t run0 = static_cast<uint32_t>(into.runs.size()), voxel0 = static_cast<uint32_t>(into.voxels.size());
  into.line_runs.pop_back();  // the closing entry becomes next's first line
  const size_t l0 = into.line_runs.size(), r0 = into.runs.size(), v0 = into.voxels.size();
  // Copied as bytes (the view may lie in a received buffer), then rebased.
  into.line_runs.resize(l0 + next.n_lines + 1);
  std::memcpy(into.line_runs.data() + l0, next.line_runs, (next.n_lines + 1) * sizeof(uint32_t));
  for (size_t n = l0; n < into.line_runs.size(); ++n) into.line_runs[n] += run0;
  into.runs.resize(r0 + next.n_runs);
  std::memcpy(into.runs.data() + r0, next.runs, next.n_runs * sizeof(Run));
  for (size_t n = r0; n < into.runs.size(); ++n) into.runs[n].data += voxel0;
  into.voxels.resize(v0 + next.n_voxels);
  std::memcpy(into.voxels.data() + v0, next.voxels, next.n_voxels * sizeof(Voxel));
  into.k_end = next.k_end;
  into.stored_voxels += next.stored_voxels;
  into.max_line_runs = std::max(into.max_line_runs, next.max_line_runs);
}

template void append_slices(RleVolume<VoxelUnshaded>&, const RleSlices<VoxelUnshaded>&);
template void append_slices(RleVolume<VoxelShaded>&, const RleSlices<VoxelShaded>&);
template RleVolume<VoxelUnshaded> encode_rle(const EncodeInput&, const ReuseLines<VoxelUnshaded>&);
template RleVolume<VoxelShaded> encode_rle(const EncodeInput&, const ReuseLines<VoxelShaded>&);

}  // namespace sw
