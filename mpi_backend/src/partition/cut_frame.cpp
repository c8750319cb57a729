// cut_frame.cpp: cut-axis view of a factorization, equal-weight cuts and the strip module footprint.
#include "partition/cut_frame.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace sw {

CutFrame make_cut_frame(const ViewFactorization& f, CutAxis axis) {
  CutFrame fr;
  fr.axis = axis;
  const bool u = axis == CutAxis::u;
  fr.n_cut = u ? f.ni : f.nj;
  fr.n_other = u ? f.nj : f.ni;
  fr.nk = f.nk;
  fr.extent = u ? f.inter_width : f.inter_height;
  fr.other_extent = u ? f.inter_height : f.inter_width;
  fr.shear = u ? f.shear_i : f.shear_j;
  fr.front_is_high_k = f.front_is_high_k;
  fr.io.resize(f.nk);
  fr.jo.resize(f.nk);
  for (int k = 0; k < f.nk; ++k) {
    // The renderer's integer slice offsets (render/slice_compositing.cpp): io = floor(offset_u(k)).
    double oc = u ? f.offset_u(k) : f.offset_v(k), oo = u ? f.offset_v(k) : f.offset_u(k);
    fr.io[k] = static_cast<int>(std::floor(oc));
    fr.jo[k] = static_cast<int>(std::floor(oo));
  }
  return fr;
}

int CutFrame::column_of(int k, int l) const { return std::clamp(l + io[k], 0, std::max(extent - 1, 0)); }

Range CutFrame::owned_lines(int k, Range strip) const {
  if (strip.empty()) return Range{};
  // Lines l with column_of(k, l) in the strip: the first strip also takes columns below 0
  // and the last those above (only reachable through round-off in floor(offset)).
  int lo = strip.lo <= 0 ? 0 : strip.lo - io[k];
  int hi = strip.hi >= extent ? n_cut : strip.hi - io[k];
  Range r = intersect(Range{lo, hi}, Range{0, n_cut});
  return r.empty() ? Range{} : r;
}

Range CutFrame::needed_lines(int k, Range strip) const {
  if (strip.empty()) return Range{};
  // Pixels [U0, U1] read taps u-io-1 and u-io: lines [U0-io-1, U1-io] inclusive.
  Range r = intersect(Range{strip.lo - io[k] - 1, strip.hi + 1 - io[k]}, Range{0, n_cut});
  return r.empty() ? Range{} : r;
}

Range CutFrame::footprint(int k) const {
  Range r = intersect(Range{io[k], io[k] + n_cut + 1}, Range{0, extent});
  return r.empty() ? Range{} : r;
}

Range CutFrame::other_footprint(int k) const {
  Range r = intersect(Range{jo[k], jo[k] + n_other + 1}, Range{0, other_extent});
  return r.empty() ? Range{} : r;
}

std::vector<int64_t> column_voxels(const CutFrame& fr, Range slices) {
  // Difference array: slice k adds n_other to columns [io(k), io(k) + n_cut).
  std::vector<int64_t> d(fr.extent + 1, 0);
  for (int k = slices.lo; k < slices.hi; ++k) {
    // Lines land on columns [io, io + n_cut); lines clamped by column_of pile onto the end columns.
    int lo = fr.io[k], hi = fr.io[k] + fr.n_cut;
    int below = lo < 0 ? -lo : 0, above = hi > fr.extent ? hi - fr.extent : 0;  // clamped lines
    lo = std::max(lo, 0);
    hi = std::min(hi, fr.extent);
    d[lo] += fr.n_other;
    d[hi] -= fr.n_other;
    d[0] += int64_t(below) * fr.n_other;
    d[1] -= int64_t(below) * fr.n_other;
    d[fr.extent - 1] += int64_t(above) * fr.n_other;
    d[fr.extent] -= int64_t(above) * fr.n_other;
  }
  std::vector<int64_t> c(fr.extent, 0);
  int64_t run = 0;  // running sum of the difference array
  for (int u = 0; u < fr.extent; ++u) c[u] = run += d[u];
  return c;
}

std::vector<int64_t> column_costs(const CutFrame& fr, const ColumnCost& cost, Range slices) {
  std::vector<int64_t> c(fr.extent, 0);
  if (fr.extent <= 0 || fr.n_cut <= 0) return c;
  // Ownership rule: line l of slice k lives in column column_of(k, l) = clamp(l + io(k), 0, extent - 1).
  // The lines that land inside the image are one run of columns, added as a contiguous row (the
  // compiler's vector lanes); the clamped ones at either end are a prefix sum each. The per-line
  // clamp and scatter were half of the pool's plan stage at P = 2 (perf, cthead 512 1-degree orbit).
  int64_t* out = c.data();
  for (int k = slices.lo; k < slices.hi; ++k) {
    const int io = fr.io[k];
    const int lo = std::clamp(-io, 0, fr.n_cut);               // lines [0, lo) clamp to column 0
    const int hi = std::clamp(fr.extent - io, lo, fr.n_cut);   // lines [hi, n_cut) clamp to column extent - 1
    const int64_t* row = &cost.count[size_t(k) * fr.n_cut];
    const int64_t* pre = &cost.prefix[size_t(k) * (fr.n_cut + 1)];
    out[0] += pre[lo];
    int64_t* __restrict dst = out + (lo + io);  // line l in [lo, hi) lands on column l + io
    const int64_t* __restrict src = row + lo;
    for (int n = 0; n < hi - lo; ++n) dst[n] += src[n];
    out[fr.extent - 1] += pre[fr.n_cut] - pre[hi];
  }
  return c;
}

namespace {

// Prefix sums W[0..n] of w.
std::vector<int64_t> prefix_sums(const std::vector<int64_t>& w) {
  std::vector<int64_t> s(w.size() + 1, 0);
  for (size_t i = 0; i < w.size(); ++i) s[i + 1] = s[i] + w[i];
  return s;
}

// Boundary b in [lo, hi] whose W(b) is nearest `target`, ties to the lower b.
int nearest_boundary_to(const std::vector<int64_t>& W, int lo, int hi, double target) {
  int a = lo, b = hi + 1;
  while (a < b) {
    int m = a + (b - a) / 2;
    if (double(W[m]) >= target)
      b = m;
    else
      a = m + 1;
  }
  if (a > hi) return hi;
  if (a == lo) return lo;
  return target - double(W[a - 1]) <= double(W[a]) - target ? a - 1 : a;
}

// Boundary b in [lo, hi] whose W(b) * parts is nearest target (= p * total), ties to the lower b.
int nearest_boundary(const std::vector<int64_t>& W, int lo, int hi, int64_t parts, int64_t target) {
  // First b in [lo, hi] with W(b) * parts >= target.
  int a = lo, b = hi + 1;
  while (a < b) {
    int m = a + (b - a) / 2;
    if (W[m] * parts >= target)
      b = m;
    else
      a = m + 1;
  }
  if (a > hi) return hi;
  if (a == lo) return lo;
  int64_t above = W[a] * parts - target, below = target - W[a - 1] * parts;  // both >= 0
  return below <= above ? a - 1 : a;
}

// The cut loop shared by equal_cuts and share_cuts. nearest(W, lo, hi, p) is the
// boundary in [lo, hi] whose prefix sum W(b) is nearest part p's target in W.
template <class Nearest>
std::vector<int> place_cuts(const std::vector<int64_t>& w, int parts, const std::vector<int64_t>* secondary,
                            Nearest nearest) {
  const int n = static_cast<int>(w.size());
  if (secondary && secondary->size() != w.size()) throw std::invalid_argument("cuts: secondary size mismatch");
  std::vector<int64_t> W = prefix_sums(w), S;
  if (secondary) S = prefix_sums(*secondary);
  std::vector<int> b(parts + 1, 0);
  b[parts] = n;
  for (int p = 1; p < parts; ++p) {
    int at = nearest(W, 0, n, p);
    // The run of boundaries with the same prefix sum (items of zero weight around `at`).
    int lo = at, hi = at;
    while (lo > 0 && W[lo - 1] == W[at]) --lo;
    while (hi < n && W[hi + 1] == W[at]) ++hi;
    if (secondary) {
      // Inside the run the secondary weights decide, and then their own zero run.
      int s = nearest(S, lo, hi, p);
      int slo = s, shi = s;
      while (slo > lo && S[slo - 1] == S[s]) --slo;
      while (shi < hi && S[shi + 1] == S[s]) ++shi;
      lo = slo;
      hi = shi;
    }
    // Zero-weight items at either end join the neighbouring part, so no part is
    // made of them alone; inside, the lower boundary.
    at = hi == n ? n : lo;
    b[p] = std::max(at, b[p - 1]);
  }
  return b;
}

}  // namespace

std::vector<int> equal_cuts(const std::vector<int64_t>& w, int parts, const std::vector<int64_t>* secondary) {
  if (parts < 1) throw std::invalid_argument("equal_cuts: parts must be >= 1");
  // Integer targets p * total against W(b) * parts: exact, as the paper's formulas are checked against.
  return place_cuts(w, parts, secondary, [parts](const std::vector<int64_t>& W, int lo, int hi, int p) {
    return nearest_boundary(W, lo, hi, parts, int64_t(p) * W.back());
  });
}

std::vector<int> share_cuts(const std::vector<int64_t>& w, const std::vector<double>& shares,
                            const std::vector<int64_t>* secondary) {
  const int parts = static_cast<int>(shares.size());
  if (parts < 1) throw std::invalid_argument("share_cuts: no shares");
  double sum = 0;
  for (double s : shares) {
    if (!(s > 0)) throw std::invalid_argument("share_cuts: shares must be > 0");
    sum += s;
  }
  std::vector<double> before(parts, 0);  // fraction of the total before boundary p
  for (int p = 1; p < parts; ++p) before[p] = before[p - 1] + shares[p - 1] / sum;
  return place_cuts(w, parts, secondary, [&before](const std::vector<int64_t>& W, int lo, int hi, int p) {
    return nearest_boundary_to(W, lo, hi, before[p] * double(W.back()));
  });
}

Module strip_module(const CutFrame& fr, const ColumnCost& cost, Range strip, Range slices) {
  Module m;
  m.slices = slices;
  m.strip = strip;
  m.needed.resize(slices.size());
  m.owned.resize(slices.size());
  Range cut_span{INT_MAX, INT_MIN}, other_span{INT_MAX, INT_MIN};  // union of touched footprints
  bool any = false;                                                // some slice reads a voxel
  for (int k = slices.lo; k < slices.hi; ++k) {
    Range need = fr.needed_lines(k, strip), own = fr.owned_lines(k, strip);
    m.needed[k - slices.lo] = need;
    m.owned[k - slices.lo] = own;
    m.voxel_count += int64_t(own.size()) * fr.n_other;
    m.nontransparent_count += cost.sum(k, own);
    if (need.empty()) continue;
    any = true;
    Range fc = fr.footprint(k), fo = fr.other_footprint(k);
    cut_span = Range{std::min(cut_span.lo, fc.lo), std::max(cut_span.hi, fc.hi)};
    other_span = Range{std::min(other_span.lo, fo.lo), std::max(other_span.hi, fo.hi)};
  }
  m.empty = !any;
  if (any) {
    // The strip computes its columns plus the one above that the warp reads.
    Range cols = intersect(intersect(Range{strip.lo, strip.hi + 1}, Range{0, fr.extent}), cut_span);
    Range& ru = fr.axis == CutAxis::u ? m.region_u : m.region_v;
    Range& rv = fr.axis == CutAxis::u ? m.region_v : m.region_u;
    ru = cols;
    rv = other_span;
  }
  return m;
}

std::vector<Range> final_ranges(const std::vector<Range>& strips, const std::vector<bool>& active) {
  const int n = static_cast<int>(strips.size());
  std::vector<Range> r(n, Range{});
  std::vector<int> act;  // indices of active strips
  for (int s = 0; s < n; ++s)
    if (active[s] && !strips[s].empty()) act.push_back(s);
  if (act.empty()) {
    // Nothing to draw: the first non-empty strip owns the (transparent) plane.
    for (int s = 0; s < n; ++s)
      if (!strips[s].empty()) {
        r[s] = Range{INT_MIN, INT_MAX};
        return r;
      }
    if (n > 0) r[0] = Range{INT_MIN, INT_MAX};
    return r;
  }
  for (size_t a = 0; a < act.size(); ++a) {
    int s = act[a];
    r[s].lo = a == 0 ? INT_MIN : strips[s].lo;
    r[s].hi = a + 1 == act.size() ? INT_MAX : strips[act[a + 1]].lo;
  }
  return r;
}

std::vector<int> equal_width_cuts(int extent, int parts) {
  std::vector<int> b(parts + 1);
  for (int p = 0; p <= parts; ++p) b[p] = static_cast<int>(int64_t(p) * extent / parts);
  return b;
}

Partition partition_header(const std::string& method, const CutFrame& fr, Compositing c, Grid grid) {
  Partition p;
  p.method = method;
  p.tan_theta = std::fabs(fr.shear);
  p.cut_axis = fr.axis;
  p.grid = grid;
  p.compositing = c;
  p.n_cut = fr.n_cut;
  p.n_other = fr.n_other;
  p.nk = fr.nk;
  p.extent = fr.extent;
  p.other_extent = fr.other_extent;
  return p;
}

PartitionCase classify_case(double t, int parts) {
  double m = 2.0 / parts;  // the paper's M = 2/P (algorithm step 2)
  if (std::fabs(t - m) <= 1e-9 * m) return PartitionCase::exact;
  return t > m ? PartitionCase::steep : PartitionCase::shallow;
}

CutAxis default_cut_axis(const ViewFactorization& f) {
  return std::fabs(f.shear_i) > std::fabs(f.shear_j) ? CutAxis::u : CutAxis::v;
}

CutAxis resolve_cut_axis(const ViewFactorization& f, const PartitionOptions& o) {
  return o.cut_axis ? *o.cut_axis : default_cut_axis(f);
}

}  // namespace sw
