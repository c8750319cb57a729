// view_work_test.cpp: the opacity pass's counts against brute force, and early termination behind a wall.
#include "partition/view_work.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>

#include "partition/column_cost.h"
#include "partition/testing.h"

namespace sw {
namespace {

TEST(ViewWork, RunsAreTheLinesRunsAndSamplesCoverTheFootprint) {
  const std::array<int, 3> d{9, 7, 6};
  std::mt19937 rng(11);
  std::vector<uint16_t> cls(size_t(d[0]) * d[1] * d[2]);
  for (auto& c : cls) c = rng() % 3;  // class 0 transparent
  std::vector<uint8_t> mask(cls.size());
  for (size_t n = 0; n < cls.size(); ++n) mask[n] = cls[n] != 0;
  const CostProjections p = cost_projections(mask, d);
  for (double az : {20.0, 110.0, 200.0})
    for (double el : {10.0, 70.0}) {
      View v;
      v.azimuth = az;
      v.elevation = el;
      const ViewFactorization f = test::view_factorization(v, d, Vec3{1, 1, 1});
      const ViewWork w = estimate_view_work(cls.data(), d, {0.0f, 0.2f, 0.5f}, f, 1.0f, 0.0f);
      ASSERT_TRUE(w.fits(f));
      const ColumnCost ci = column_cost(p, f.axis_k, f.axis_i), cj = column_cost(p, f.axis_k, f.axis_j);
      auto at = [&](int i, int j, int k) {
        int q[3];
        q[f.axis_i] = i;
        q[f.axis_j] = j;
        q[f.axis_k] = k;
        return mask[(size_t(q[2]) * d[1] + q[1]) * d[0] + q[0]] != 0;
      };
      for (int k = 0; k < f.nk; ++k) {
        // Every non-transparent voxel reaches its pixel (u - io, v - jo) with weight (1-fu)(1-fv) > 0, and a
        // sample blends at most four voxels: NT <= samples <= 4 NT in every slice; both tables add up alike.
        int64_t nt = 0, si = 0, sj = 0;
        for (int i = 0; i < f.ni; ++i) nt += ci.at(k, i), si += w.composited_i[size_t(k) * f.ni + i];
        for (int j = 0; j < f.nj; ++j) sj += w.composited_j[size_t(k) * f.nj + j];
        EXPECT_EQ(si, sj);
        EXPECT_GE(si, nt);
        EXPECT_LE(si, 4 * nt);
        for (int j = 0; j < f.nj; ++j) {
          int64_t runs = 0;
          for (int i = 0; i < f.ni; ++i) runs += at(i, j, k) && (i == 0 || !at(i - 1, j, k));
          EXPECT_EQ(w.runs_j[size_t(k) * f.nj + j], runs) << "az " << az << " el " << el;
        }
        for (int i = 0; i < f.ni; ++i) {
          int64_t starts = 0;
          for (int j = 0; j < f.nj; ++j) starts += at(i, j, k) && (i == 0 || !at(i - 1, j, k));
          EXPECT_EQ(w.runs_i[size_t(k) * f.ni + i], starts);
          int64_t crossing = 0;  // runs through i that began before it
          for (int j = 0; j < f.nj; ++j) crossing += at(i, j, k) && i > 0 && at(i - 1, j, k);
          EXPECT_EQ(w.crossing_i[size_t(k) * f.ni + i], crossing);
        }
      }
    }
}

TEST(ViewWork, ScanlineBoundsAreEachSlicesFirstAndPastItsLastScanlineWithARun) {
  // A sparse volume (about 1 voxel in 25 non-transparent) with slice z = 4 left empty.
  const std::array<int, 3> d{10, 9, 8};
  std::mt19937 rng(3);
  std::vector<uint16_t> cls(size_t(d[0]) * d[1] * d[2]);
  for (auto& c : cls) c = rng() % 25 == 0 ? 1 : 0;
  for (int y = 0; y < d[1]; ++y)
    for (int x = 0; x < d[0]; ++x) cls[(size_t(4) * d[1] + y) * d[0] + x] = 0;  // z = 4 empty
  int z_views = 0;  // views along z: the ones whose slices include the empty one
  for (double az : {15.0, 100.0}) {
    for (double el : {5.0, 80.0}) {
      View v;
      v.azimuth = az;
      v.elevation = el;
      const ViewFactorization f = test::view_factorization(v, d, Vec3{1, 1, 1});
      const ViewWork w = estimate_view_work(cls.data(), d, {0.0f, 0.4f}, f, 0.95f, 0.0f);
      z_views += f.axis_k == 2;
      ASSERT_EQ(w.j_lo.size(), size_t(f.nk));
      ASSERT_EQ(w.j_hi.size(), size_t(f.nk));
      int empty = 0;
      for (int k = 0; k < f.nk; ++k) {
        int lo = f.nj, hi = 0;  // brute force: scanlines j of slice k holding a non-transparent voxel
        for (int j = 0; j < f.nj; ++j)
          for (int i = 0; i < f.ni; ++i) {
            int q[3];
            q[f.axis_i] = i;
            q[f.axis_j] = j;
            q[f.axis_k] = k;
            if (cls[(size_t(q[2]) * d[1] + q[1]) * d[0] + q[0]]) lo = std::min(lo, j), hi = std::max(hi, j + 1);
          }
        if (hi == 0) {
          ++empty;
          EXPECT_EQ(w.j_lo[k], w.j_hi[k]) << "an empty slice walks no scanline";
        } else {
          EXPECT_EQ(w.j_lo[k], lo) << "az " << az << " el " << el << " k " << k;
          EXPECT_EQ(w.j_hi[k], hi) << "az " << az << " el " << el << " k " << k;
        }
      }
      if (f.axis_k == 2) { EXPECT_GE(empty, 1) << "slice z = 4 is empty"; }
    }
  }
  EXPECT_GE(z_views, 1) << "no view along z: the empty slice was never walked";
}

TEST(ViewWork, WithoutShearSamplesAreTheNonTransparentVoxelsOfEachLine) {
  const std::array<int, 3> d{9, 7, 6};
  std::mt19937 rng(12);
  std::vector<uint16_t> cls(size_t(d[0]) * d[1] * d[2]);
  for (auto& c : cls) c = rng() % 2;
  std::vector<uint8_t> mask(cls.begin(), cls.end());
  const CostProjections p = cost_projections(mask, d);
  const ViewFactorization f = test::sheared_factorization(9, 7, 6, 0.0, 0.0);
  const ViewWork w = estimate_view_work(cls.data(), d, {0.0f, 0.3f}, f, 1.0f, 0.0f);
  const ColumnCost ci = column_cost(p, 2, 0), cj = column_cost(p, 2, 1);
  for (int k = 0; k < 6; ++k) {
    for (int i = 0; i < 9; ++i) EXPECT_EQ(w.composited_i[size_t(k) * 9 + i], ci.at(k, i));
    for (int j = 0; j < 7; ++j) EXPECT_EQ(w.composited_j[size_t(k) * 7 + j], cj.at(k, j));
  }
}

TEST(ViewWork, NothingBehindAnOpaqueFrontSliceIsComposited) {
  // Straight along z (no shear, i = x, j = y, k = z): make the front slice opaque, everything else half opaque.
  const std::array<int, 3> d{8, 8, 10};
  const ViewFactorization f = test::sheared_factorization(8, 8, 10, 0.0, 0.0);
  ASSERT_EQ(f.axis_k, 2);
  const int front = f.slice_at(0);
  std::vector<uint16_t> cls(size_t(8) * 8 * 10, 1);
  for (size_t n = 0; n < 64; ++n) cls[size_t(front) * 64 + n] = 2;
  const ViewWork w = estimate_view_work(cls.data(), d, {0.0f, 0.5f, 1.0f}, f, 0.95f, 0.0f);
  for (int k = 0; k < f.nk; ++k) {
    int64_t s = 0;
    for (int i = 0; i < f.ni; ++i) s += w.composited_i[size_t(k) * f.ni + i];
    EXPECT_EQ(s, k == front ? 64 : 0) << "slice " << k;
  }
  // Half-opaque slices only: alpha 0.5, 0.75, 0.875, 0.9375, 0.96875 reaches 0.95 after 5 samples.
  std::vector<uint16_t> half(cls.size(), 1);
  const ViewWork h = estimate_view_work(half.data(), d, {0.0f, 0.5f}, f, 0.95f, 0.0f);
  int64_t total = 0;
  for (int64_t c : h.composited_j) total += c;
  EXPECT_EQ(total, 5 * 64);
  EXPECT_THROW(estimate_view_work(half.data(), {8, 8, 9}, {0.0f, 0.5f}, f, 0.95f, 0.0f), std::invalid_argument);
}

}  // namespace
}  // namespace sw
