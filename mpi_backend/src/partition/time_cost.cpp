// time_cost.cpp: the module time model, its calibration, and minimax cuts on it.
#include "partition/time_cost.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace sw {

TimeModel calibrated_time_model() {
  // Least-squares fit (relative error) of thread CPU time over 51192 module renders on this machine
  // (scripts/scaling_report.py's balanced run, bench_scaling --work-only --methods
  // 1d,2d,1d@v,2d@v,1d-balanced,2d-balanced, P = 8..64, the six paper samples, three views, distributed
  // residency, ERT 0.95), refitted after 99a36bf (the compositing loop visits only the rows between a
  // slice's first and last line with a run): per_line fell from 10.85 to 1.24 ns and the samples now
  // weigh 9.0 ns each instead of 0.35 (the old constants balanced runs and scanlines, and left the strips
  // whose rays composite many samples per run, the sheared parallelogram's edges, 1.3-2.5x their share).
  // Median |error| 19%, R^2 see results/scaling/README.md; per-sample fits move per_sample 6-20 ns.
  TimeModel m;
  m.per_module = 5450;
  m.per_line = 1.24;
  m.per_run = 105;
  m.per_sample = 9.0;
  return m;
}

double predicted_ns(const TimeModel& m, const TimeTerms& t) {
  if (t.empty) return 0;
  return m.per_module + m.per_line * t.lines + m.per_run * t.runs + m.per_sample * t.samples;
}

std::vector<int> minimax_cuts(int n, const std::vector<double>& shares, const std::function<double(int, int)>& cost) {
  const int parts = static_cast<int>(shares.size());
  if (parts < 1) throw std::invalid_argument("minimax_cuts: no parts");
  double sum = 0, smallest = shares.front();
  for (double s : shares) {
    if (!(s > 0)) throw std::invalid_argument("minimax_cuts: shares must be > 0");
    sum += s;
    smallest = std::min(smallest, s);
  }
  std::vector<double> cap(parts);  // part p may take cap[p] * T
  for (int p = 0; p < parts; ++p) cap[p] = shares[p] / sum * parts;
  std::vector<int> b(parts + 1, 0);
  // Greedy for a bound T: every part but the last as long as it stays within its capacity.
  auto fill = [&](double T) {
    int a = 0;
    for (int p = 0; p + 1 < parts; ++p) {
      int lo = a, hi = n;  // largest end e in [a, n] with cost(a, e) <= cap T (cost(a, a) = 0)
      while (lo < hi) {
        const int m = lo + (hi - lo + 1) / 2;
        if (cost(a, m) <= cap[p] * T) lo = m;
        else hi = m - 1;
      }
      b[p + 1] = a = lo;
    }
    b[parts] = n;
    return cost(a, n) <= cap[parts - 1] * T;
  };
  double lo = 0, hi = cost(0, n) / (smallest / sum * parts);  // one part can take everything
  if (!(hi > 0)) {
    fill(0);
    return b;
  }
  for (int it = 0; it < 60 && hi - lo > 1e-9 * hi; ++it) {
    const double mid = 0.5 * (lo + hi);
    if (fill(mid)) hi = mid;
    else lo = mid;
  }
  fill(hi);
  return b;
}

StripTime::StripTime(const CutFrame& fr, const ColumnCost& nt, const ViewWork* work, const TimeModel& model)
    : fr_(fr), model_(model), nt_(nt), io_sorted_(fr.io) {
  std::sort(io_sorted_.begin(), io_sorted_.end());
  const bool u = fr.axis == CutAxis::u;
  if (work && work->nk == fr.nk && (u ? work->ni : work->nj) == fr.n_cut && (u ? work->nj : work->ni) == fr.n_other) {
    runs_ = make_column_cost(fr.nk, fr.n_cut, u ? work->runs_i : work->runs_j);
    ert_ = make_column_cost(fr.nk, fr.n_cut, u ? work->composited_i : work->composited_j);
    has_runs_ = true;
    if (u && work->crossing_i.size() == size_t(fr.nk) * fr.n_cut) {
      crossing_ = make_column_cost(fr.nk, fr.n_cut, work->crossing_i);
      // A strip [U0, U1) owns lines from U0 - io(k) of slice k: the runs crossing that line come with it.
      cross_col_.assign(size_t(fr.extent) + 1, 0.0);
      for (int c = 0; c <= fr.extent; ++c)
        for (int k = 0; k < fr.nk; ++k) {
          const int l = c - fr.io[k];
          if (l > 0 && l < fr.n_cut) cross_col_[c] += double(crossing_.at(k, l));
        }
    }
  }
  // Per column (ownership rule), full depth: owned cells, runs, samples with and without the estimate.
  // Without an estimate (the pool's frames) runs count 0 and the samples are the non-transparent
  // voxels: those tables are not built (the plan stage ran 4 of them per axis, 1.4-2.3 ms a frame at P = 2).
  const Range all{0, fr.nk};
  auto prefix = [](const std::vector<int64_t>& v, double scale) {
    std::vector<double> p(v.size() + 1, 0);
    for (size_t n = 0; n < v.size(); ++n) p[n + 1] = p[n] + double(v[n]) * scale;
    return p;
  };
  pre_cells_ = prefix(column_voxels(fr, all), fr.n_other > 0 ? 1.0 / fr.n_other : 0.0);
  pre_nt_ = prefix(column_costs(fr, nt_, all), 1);
  pre_runs_ = has_runs_ ? prefix(column_costs(fr, runs_, all), 1) : std::vector<double>(pre_nt_.size(), 0.0);
  pre_ert_ = has_runs_ ? prefix(column_costs(fr, ert_, all), 1) : pre_nt_;
}

TimeTerms StripTime::strip_terms(int u0, int u1, int rows) const {
  TimeTerms t;
  if (u0 >= u1) return t;
  // Slices whose needed lines [U0 - io - 1, U1 + 1 - io) meet [0, n_cut): U0 - 1 - n_cut < io < U1 + 1.
  const auto first = std::upper_bound(io_sorted_.begin(), io_sorted_.end(), u0 - 1 - fr_.n_cut);
  const auto last = std::lower_bound(io_sorted_.begin(), io_sorted_.end(), u1 + 1);
  const double touched = double(last - first);
  if (touched <= 0) return t;
  t.empty = false;
  const double cells = pre_cells_[u1] - pre_cells_[u0];
  t.lines = fr_.axis == CutAxis::u ? touched * fr_.n_other : cells + 2 * touched;
  t.runs = pre_runs_[u1] - pre_runs_[u0] + (cross_col_.empty() ? 0.0 : cross_col_[u0]);
  const double ert = pre_ert_[u1] - pre_ert_[u0], nt = pre_nt_[u1] - pre_nt_[u0];
  t.samples = (ert + (rows - 1) * nt) / rows;
  return t;
}

TimeTerms StripTime::terms(Range strip, Range slices, bool front) const {
  TimeTerms t;
  const ColumnCost& samples = front && has_runs_ ? ert_ : nt_;
  for (int k = slices.lo; k < slices.hi; ++k) {
    const Range need = fr_.needed_lines(k, strip), own = fr_.owned_lines(k, strip);
    if (need.empty()) continue;
    t.empty = false;
    t.lines += fr_.axis == CutAxis::u ? fr_.n_other : own.size() + 2;  // owned plus a halo line per side
    if (has_runs_) t.runs += double(runs_.sum(k, own)) + (own.empty() ? 0.0 : crossing_at(k, own.lo));
    t.samples += double(samples.sum(k, own));
  }
  return t;
}

double StripTime::crossing_at(int k, int first_line) const {
  if (crossing_.count.empty() || first_line <= 0 || first_line >= fr_.n_cut) return 0;
  return double(crossing_.at(k, first_line));
}

std::vector<int> StripTime::strip_cuts(int parts, const std::vector<double>& shares, int rows) const {
  const std::vector<double> s = int(shares.size()) == parts ? shares : std::vector<double>(parts, 1.0);
  return minimax_cuts(fr_.extent, s, [&](int a, int b) { return predicted_ns(model_, strip_terms(a, b, rows)); });
}

std::vector<int> StripTime::slab_cuts(Range strip, int parts) const {
  // Items in front-to-back order n = 0 .. nk-1 (slice k = n, or nk-1-n when the front is high k);
  // per slice: its terms as the front slab's (estimate) and as a later slab's (non-transparent).
  const int nk = fr_.nk;
  auto slice_of = [&](int n) { return fr_.front_is_high_k ? nk - 1 - n : n; };
  std::vector<double> front(nk + 1, 0), back(nk + 1, 0);  // prefix sums in item order, without per_module
  std::vector<int> touched(nk + 1, 0);
  TimeModel no_setup = model_;
  no_setup.per_module = 0;
  for (int n = 0; n < nk; ++n) {
    const int k = slice_of(n);
    const TimeTerms f = terms(strip, Range{k, k + 1}, true), b = terms(strip, Range{k, k + 1}, false);
    front[n + 1] = front[n] + predicted_ns(no_setup, f);
    back[n + 1] = back[n] + predicted_ns(no_setup, b);
    touched[n + 1] = touched[n] + (f.empty ? 0 : 1);
  }
  std::vector<int> items = minimax_cuts(nk, std::vector<double>(parts, 1.0), [&](int a, int b) {
    if (touched[b] == touched[a]) return 0.0;
    const std::vector<double>& c = a == 0 ? front : back;
    return model_.per_module + c[b] - c[a];
  });
  // Back to slice boundaries in increasing k (slab i of the grid is the i-th in increasing k).
  std::vector<int> cuts(parts + 1);
  for (int p = 0; p <= parts; ++p) cuts[p] = fr_.front_is_high_k ? nk - items[parts - p] : items[p];
  return cuts;
}

}  // namespace sw
