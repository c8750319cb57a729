// view_work.cpp: the front-to-back opacity pass behind the time-balanced cuts' estimate of composited work.
#include "partition/view_work.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "render/classification.h"

namespace sw {

ViewWork estimate_view_work(const uint16_t* classes, std::array<int, 3> dims, const std::vector<float>& alpha,
                            const ViewFactorization& f, float ert_threshold, float min_opacity) {
  std::array<int, 3> fd{0, 0, 0};
  fd[f.axis_i] = f.ni;
  fd[f.axis_j] = f.nj;
  fd[f.axis_k] = f.nk;
  if (fd != dims) throw std::invalid_argument("estimate_view_work: the factorization is for another volume size");
  ViewWork w;
  w.axis_k = f.axis_k;
  w.ni = f.ni;
  w.nj = f.nj;
  w.nk = f.nk;
  w.composited_i.assign(size_t(f.nk) * f.ni, 0);
  w.composited_j.assign(size_t(f.nk) * f.nj, 0);
  w.runs_i.assign(size_t(f.nk) * f.ni, 0);
  w.runs_j.assign(size_t(f.nk) * f.nj, 0);
  w.crossing_i.assign(size_t(f.nk) * f.ni, 0);
  w.j_lo.assign(size_t(f.nk), 0);
  w.j_hi.assign(size_t(f.nk), 0);
  // Per class: the opacity a voxel adds, 0 for a transparent class (render/classification.h).
  std::vector<float> a_d(alpha.size());
  for (size_t c = 0; c < alpha.size(); ++c)
    a_d[c] = alpha[c] > min_opacity ? corrected_alpha(alpha[c], f.sample_length) : 0.0f;
  const std::array<size_t, 3> stride{1, size_t(dims[0]), size_t(dims[0]) * dims[1]};  // per object axis
  const size_t si = stride[f.axis_i], sj = stride[f.axis_j], sk = stride[f.axis_k];
  const int W = f.inter_width, H = f.inter_height, ni = f.ni, nj = f.nj;
  std::vector<float> acc(size_t(W) * H, 0.0f);  // accumulated alpha per intermediate pixel
  // The slice's opacities with a zero border: a[(j + 1) * (ni + 2) + i + 1] = opacity of voxel (i, j).
  const int pitch = ni + 2;
  std::vector<float> a(size_t(pitch) * (nj + 2), 0.0f);
  for (int n = 0; n < f.nk; ++n) {
    const int k = f.slice_at(n);  // front to back
    int64_t* ci = &w.composited_i[size_t(k) * ni];
    int64_t* cj = &w.composited_j[size_t(k) * nj];
    int64_t* ri = &w.runs_i[size_t(k) * ni];
    int64_t* rj = &w.runs_j[size_t(k) * nj];
    int64_t* xi = &w.crossing_i[size_t(k) * ni];
    bool any = false;
    int j_first = nj, j_last = -1;  // scanlines of slice k with a run
    for (int j = 0; j < nj; ++j) {
      const uint16_t* line = classes + size_t(k) * sk + size_t(j) * sj;
      float* row = &a[size_t(j + 1) * pitch + 1];
      bool in_run = false;
      for (int i = 0; i < ni; ++i) {
        const float x = row[i] = a_d[line[size_t(i) * si]];
        if (x <= 0) {
          in_run = false;
          continue;
        }
        any = true;
        j_first = std::min(j_first, j);
        j_last = j;
        if (!in_run) {
          ++ri[i];
          ++rj[j];
          in_run = true;
        } else {
          ++xi[i];  // the run began before i
        }
      }
    }
    if (!any) continue;
    w.j_lo[k] = j_first;
    w.j_hi[k] = j_last + 1;
    // The renderer's sample (render/slice_compositing.h): pixel (u, v) blends voxels u-io-1, u-io (weights
    // fu, 1-fu) of lines v-jo-1, v-jo (fv, 1-fv); it counts when its opacity is > 0 and the pixel is open.
    const ViewFactorization::Shift sh = f.shift(k);
    const int io = sh.io, jo = sh.jo;
    const float fu = sh.fu, fv = sh.fv;
    for (int y = 0; y <= nj; ++y) {  // pixel row v = y + jo reads lines y - 1 (A) and y (B)
      const int v = y + jo;
      if (v < 0 || v >= H) continue;
      const float* A = &a[size_t(y) * pitch];      // slot x: voxel x - 1 of line y - 1
      const float* B = &a[size_t(y + 1) * pitch];  // of line y
      float* px = &acc[size_t(v) * W];
      const int jl = std::min(std::max(y, 0), nj - 1);  // the line a sample of this row is counted on
      for (int x = 0; x <= ni; ++x) {  // pixel u = x + io reads voxels x - 1 and x
        const float s = fv * (fu * A[x] + (1 - fu) * A[x + 1]) + (1 - fv) * (fu * B[x] + (1 - fu) * B[x + 1]);
        if (!(s > 0)) continue;
        const int u = x + io;
        if (u < 0 || u >= W || px[u] >= ert_threshold) continue;
        px[u] += (1.0f - px[u]) * s;
        ++ci[std::min(x, ni - 1)];
        ++cj[jl];
      }
    }
  }
  return w;
}

}  // namespace sw
