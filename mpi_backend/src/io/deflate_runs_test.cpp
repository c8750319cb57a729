// deflate_runs_test.cpp: zlib_compress_runs's streams inflate (zlib's uncompress) to their input, at the
// edges of its run splitting (runs of 1..kMinZeroRun and around 258-byte matches), with skewed
// histograms whose Huffman codes would be deeper than 15 bits, and on random bytes; the output stays
// within zlib_runs_bound and long zero runs actually shrink.
#include "io/deflate_runs.h"

#include <gtest/gtest.h>
#include <zlib.h>

#include <algorithm>
#include <random>
#include <string>
#include <vector>

namespace sw {
namespace {

std::vector<uint8_t> compress(const std::vector<uint8_t>& in) {
  std::vector<uint8_t> out(zlib_runs_bound(in.size()));
  const size_t n = zlib_compress_runs(in.data(), in.size(), out.data());
  EXPECT_LE(n, out.size());
  out.resize(n);
  return out;
}

// Inflates with zlib and checks every byte (and the Adler-32: uncompress verifies it).
void expect_round_trip(const std::vector<uint8_t>& in, const std::string& what) {
  const std::vector<uint8_t> z = compress(in);
  std::vector<uint8_t> back(in.size() + 1);
  uLongf len = static_cast<uLongf>(back.size());
  const int err = uncompress(back.data(), &len, z.data(), static_cast<uLong>(z.size()));
  ASSERT_EQ(err, Z_OK) << what << ": zlib says " << err;
  ASSERT_EQ(len, in.size()) << what;
  back.resize(len);
  EXPECT_TRUE(back == in) << what;
}

TEST(DeflateRuns, EmptyAndTiny) {
  expect_round_trip({}, "empty");
  expect_round_trip({0}, "one zero");
  expect_round_trip({7}, "one byte");
  expect_round_trip({0, 0}, "two zeros");
  expect_round_trip({1, 2, 3}, "three bytes");
}

// Zero runs of every length from 1 to 600 between non-zero bytes, at the start, the middle and the end
// (a run shorter than the minimum stays literals; longer ones split into matches of 3..258 and 0..2 literals).
TEST(DeflateRuns, ZeroRunsOfEveryLength) {
  for (size_t run = 1; run <= 600; ++run) {
    std::vector<uint8_t> mid = {5, 9};
    mid.insert(mid.end(), run, 0);
    mid.push_back(3);
    expect_round_trip(mid, "middle run " + std::to_string(run));
    std::vector<uint8_t> start(run, 0);
    start.push_back(1);
    expect_round_trip(start, "leading run " + std::to_string(run));
    std::vector<uint8_t> end = {200};
    end.insert(end.end(), run, 0);
    expect_round_trip(end, "trailing run " + std::to_string(run));
  }
}

// Every byte value, the frequencies falling as a Fibonacci sequence: Huffman's lengths would reach
// about 25 bits, so the 15-bit limit and the repaired (complete) code are exercised.
TEST(DeflateRuns, SkewedHistogramNeedsLengthLimit) {
  std::vector<uint8_t> in;
  uint64_t a = 1, b = 1;
  for (int v = 0; v < 30; ++v) {
    in.insert(in.end(), std::min<uint64_t>(a, 200000), static_cast<uint8_t>(255 - v));
    const uint64_t c = a + b;
    a = b, b = c;
  }
  for (int v = 0; v < 226; ++v) in.push_back(static_cast<uint8_t>(v));
  std::shuffle(in.begin(), in.end(), std::mt19937(3));
  expect_round_trip(in, "skewed");
}

TEST(DeflateRuns, RandomBytesAndMixes) {
  std::mt19937 rng(11);
  for (size_t n : {1u, 7u, 8u, 9u, 63u, 1000u, 65536u, 300001u}) {
    std::vector<uint8_t> in(n);
    for (auto& x : in) x = static_cast<uint8_t>(rng());
    expect_round_trip(in, "random " + std::to_string(n));
    // Mostly zeros with random gaps: the rendered frames' shape.
    for (size_t i = 0; i < n; ++i) in[i] = rng() % 5 == 0 ? static_cast<uint8_t>(rng()) : 0;
    expect_round_trip(in, "sparse " + std::to_string(n));
  }
}

TEST(DeflateRuns, LongZeroRunsShrink) {
  std::vector<uint8_t> in(1 << 20, 0);
  in[12345] = 1;
  const std::vector<uint8_t> z = compress(in);
  EXPECT_LT(z.size(), in.size() / 100);  // 258 bytes a match of about 8 bits
  expect_round_trip(in, "a megabyte of zeros");
}

}  // namespace
}  // namespace sw
