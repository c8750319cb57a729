// time_cost.cpp: the module time model, its calibration, and minimax cuts on it.
#include "partition/time_cost.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace sw {

TimeModel calibrated_time_model(SampleKind kind) {
  // Least-squares fits (relative error) of thread CPU time on this machine, over the module renders at or above
  // their run's median time (those decide the slowest rank) of three runs of bench_scaling --work-only --views
  // 30:15,125:-20,60:40 (the six paper samples, P = 8..64 with 1d,2d,1d@v,2d@v,1d-balanced,2d-balanced, and twice
  // P = 8..20 with 1d,2d,1d-balanced,2d-balanced; distributed residency, ERT 0.95; clean builds of 420d42e with
  // these terms), one fit per voxel record:
  //   grey unshaded: the two brains (mr-brain), 13152 modules, median |error| 10%;
  //   colour or shaded: the three heads (ct-bone, shaded), the modules whose rays start at the front (15578,
  //     median |error| 9%): a slab behind another counts every non-transparent voxel as a sample, but an opaque
  //     slab ends its rays inside itself, so with those slabs per_sample fits 1.6 ns instead of 14 (and the
  //     strips, cut on the front estimate, balance worse). The engine (shaded colour too) fits apart no better
  //     (per_module 33 us, per_sample 9.4 ns, 11%); its cuts on these constants are measured against the
  //     previous ones in results/scaling/brain_check.md.
  // The constants before (one set: per_module 5450, per_line 1.24 on every scanline, per_run 105, per_sample 9.0,
  // from a build slowed by uncommitted render work) predicted the brains' modules with a 136-174% median error;
  // a brain's P x 1 grid (P = 17, 19) gave its end slabs, many thinly filled slices each, 1.5-1.9x the others' time.
  TimeModel m;
  if (kind == SampleKind::grey_unshaded) {
    m.per_module = 5530;
    m.per_slice = 290;
    m.per_line = 20.3;
    m.per_run = 27.0;
    m.per_sample = 1.37;
  } else {
    m.per_module = 919;
    m.per_slice = 388;
    m.per_line = 4.07;
    m.per_run = 21.3;
    m.per_sample = 14.3;
  }
  return m;
}

double predicted_ns(const TimeModel& m, const TimeTerms& t) {
  if (t.empty) return 0;
  return m.per_module + m.per_slice * t.slices + m.per_line * t.lines + m.per_run * t.runs + m.per_sample * t.samples;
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
    if (work->j_lo.size() == size_t(fr.nk) && work->j_hi.size() == size_t(fr.nk)) {
      j_lo_ = work->j_lo;
      j_hi_ = work->j_hi;
      if (u) {
        // Slices in increasing io (ties in k), the order io_sorted_ holds: their scanlines with runs, summed.
        std::vector<int> order(fr.nk);
        for (int k = 0; k < fr.nk; ++k) order[k] = k;
        std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return fr.io[a] < fr.io[b]; });
        pre_rows_.assign(size_t(fr.nk) + 1, 0.0);
        pre_walked_.assign(size_t(fr.nk) + 1, 0.0);
        for (int n = 0; n < fr.nk; ++n) {
          const int rows = std::max(0, j_hi_[order[n]] - j_lo_[order[n]]);
          pre_rows_[n + 1] = pre_rows_[n] + rows;
          pre_walked_[n + 1] = pre_walked_[n] + (rows > 0 ? 1 : 0);
        }
      } else {
        // Slice k's lines with runs sit at columns [io + j_lo, io + j_hi): count them per column c, at c + 2.
        std::vector<double> d(size_t(fr.extent) + 6, 0.0);
        auto at = [&](int c) { return size_t(std::clamp(c + 2, 0, fr.extent + 5)); };
        for (int k = 0; k < fr.nk; ++k)
          if (j_hi_[k] > j_lo_[k]) {
            d[at(fr.io[k] + j_lo_[k])] += 1;
            d[at(fr.io[k] + j_hi_[k])] -= 1;
            act_lo_.push_back(fr.io[k] + j_lo_[k]);
            act_hi_.push_back(fr.io[k] + j_hi_[k]);
          }
        std::sort(act_lo_.begin(), act_lo_.end());
        std::sort(act_hi_.begin(), act_hi_.end());
        pre_active_.assign(d.size() + 1, 0.0);
        double run = 0;
        for (size_t c = 0; c < d.size(); ++c) {
          run += d[c];
          pre_active_[c + 1] = pre_active_[c] + run;
        }
      }
    }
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
  if (!pre_rows_.empty()) {  // cut u: every scanline with runs of each touched slice
    t.lines = pre_rows_[last - io_sorted_.begin()] - pre_rows_[first - io_sorted_.begin()];
    t.slices = pre_walked_[last - io_sorted_.begin()] - pre_walked_[first - io_sorted_.begin()];
  } else if (!pre_active_.empty()) {  // cut v: the lines with runs among [U0 - 1, U1 + 1) - io
    auto at = [&](int c) { return pre_active_[size_t(std::clamp(c + 2, 0, int(pre_active_.size()) - 1))]; };
    t.lines = at(u1 + 1) - at(u0 - 1);
    // Slices whose lines with runs [io + j_lo, io + j_hi) meet [U0 - 1, U1 + 1): all but those ending before
    // and those starting after.
    const auto before = std::upper_bound(act_hi_.begin(), act_hi_.end(), u0 - 1) - act_hi_.begin();
    const auto after = act_lo_.end() - std::lower_bound(act_lo_.begin(), act_lo_.end(), u1 + 1);
    t.slices = double(act_lo_.size() - before - after);
  } else {
    t.lines = fr_.axis == CutAxis::u ? touched * fr_.n_other : cells + 2 * touched;
    t.slices = touched;
  }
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
    const int rows = rows_of(k, need, own);
    t.lines += rows;
    t.slices += rows > 0 ? 1 : 0;
    if (has_runs_) t.runs += double(runs_.sum(k, own)) + (own.empty() ? 0.0 : crossing_at(k, own.lo));
    t.samples += double(samples.sum(k, own));
  }
  return t;
}

int StripTime::rows_of(int k, Range need, Range own) const {
  const bool u = fr_.axis == CutAxis::u;
  if (j_lo_.empty()) return u ? fr_.n_other : own.size() + 2;  // runs not known: owned plus a halo line per side
  const Range with_runs{j_lo_[k], std::max(j_lo_[k], j_hi_[k])};
  return u ? with_runs.size() : intersect(need, with_runs).size();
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
