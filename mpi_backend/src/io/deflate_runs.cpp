// deflate_runs.cpp: zlib_compress_runs, literals and zero runs in one dynamic-Huffman deflate block.
#include "io/deflate_runs.h"

#include <libdeflate.h>

#include <algorithm>
#include <array>
#include <cstring>
#include <numeric>
#include <vector>

namespace sw {

namespace {

static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "the bit writer stores little-endian words");

constexpr size_t kMinZeroRun = 8;   // zeros in a row coded as a literal 0 and matches; fewer stay literals
constexpr int kEndOfBlock = 256;    // deflate's end-of-block symbol
constexpr int kLitLenSymbols = 286; // 0..255 literals, 256 end of block, 257..285 match lengths
constexpr int kMaxBits = 15;        // longest literal/length code deflate allows
constexpr int kMaxCodeLengthBits = 7;  // longest code-length code
// The order in which the code-length code's lengths are sent (RFC 1951 3.2.7).
constexpr int kCodeLengthOrder[19] = {16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15};

// Match Lengths: length 3..258 -> symbol 257..285, its extra bits and their value (RFC 1951 3.2.5).
struct LengthCode {
  uint16_t symbol;
  uint8_t extra_bits;
  uint8_t extra;
};

const std::array<LengthCode, 259>& length_codes() {
  static const std::array<LengthCode, 259> table = [] {
    std::array<LengthCode, 259> t{};
    static const int base[29] = {3,  4,  5,  6,  7,  8,  9,  10, 11,  13,  15,  17,  19,  23, 27,
                                 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258};
    static const int bits[29] = {0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0};
    for (int k = 0; k < 29; ++k) {
      const int last = k == 28 ? 258 : std::min(257, base[k] + (1 << bits[k]) - 1);
      for (int len = base[k]; len <= last; ++len)
        t[len] = {static_cast<uint16_t>(257 + k), static_cast<uint8_t>(bits[k]), static_cast<uint8_t>(len - base[k])};
    }
    return t;
  }();
  return table;
}

// A run of m bytes that repeat the one before them, as matches of lengths 3..258 and 0..2 literals
// left over: emit_match(length) per match, then the count of literals.
template <class EmitMatch>
size_t split_run(size_t m, EmitMatch emit_match) {
  while (m >= 3) {
    size_t take = std::min<size_t>(m, 258);
    if (m - take > 0 && m - take < 3) take = m - 3;  // leave a whole match, not 1 or 2 bytes
    emit_match(take);
    m -= take;
  }
  return m;
}

// Scanning: literal spans, each followed by a run of zeros (the last one by none).
struct Segment {
  size_t literals_at;  // first literal byte
  size_t literals;     // literal bytes
  size_t zeros;        // zero bytes after them, >= kMinZeroRun (0 for the last segment)
};

inline uint64_t load64(const uint8_t* p) {
  uint64_t v;
  std::memcpy(&v, p, 8);
  return v;
}

// The lowest set 0x80 bit marks the first zero byte of v exactly (higher ones may be false).
inline uint64_t zero_byte_flags(uint64_t v) { return (v - 0x0101010101010101ULL) & ~v & 0x8080808080808080ULL; }

void scan(const uint8_t* in, size_t n, std::vector<Segment>& segments) {
  segments.clear();
  size_t i = 0, literals_at = 0;
  while (i < n) {
    // The next zero byte.
    for (;;) {
      if (i + 8 <= n) {
        const uint64_t f = zero_byte_flags(load64(in + i));
        if (f) {
          i += static_cast<size_t>(__builtin_ctzll(f)) >> 3;
          break;
        }
        i += 8;
      } else {
        while (i < n && in[i] != 0) ++i;
        break;
      }
    }
    if (i >= n) break;
    // Its run.
    size_t j = i + 1;
    for (;;) {
      if (j + 8 <= n) {
        const uint64_t v = load64(in + j);
        if (v) {
          j += static_cast<size_t>(__builtin_ctzll(v)) >> 3;
          break;
        }
        j += 8;
      } else {
        while (j < n && in[j] == 0) ++j;
        break;
      }
    }
    if (j - i >= kMinZeroRun) {
      segments.push_back({literals_at, i - literals_at, j - i});
      literals_at = j;
    }
    i = j;
  }
  segments.push_back({literals_at, n - literals_at, 0});
}

// Huffman Codes
// Code lengths for freq[0, n), none longer than `limit`: Huffman's (two queues over the sorted
// weights), then, when too deep, clamped and repaired to a complete code (Kraft sum exactly 1; the
// deepest codes are lengthened first, then the deepest shortened while there is room), and the
// lengths given back in frequency order. Unused symbols get 0; one used symbol gets a partner.
void huffman_lengths(const uint32_t* freq, int n, int limit, uint8_t* len) {
  std::fill(len, len + n, 0);
  std::vector<int> used;
  for (int s = 0; s < n; ++s)
    if (freq[s]) used.push_back(s);
  if (used.empty()) return;
  if (used.size() == 1) {  // a complete code needs two codes of length 1
    len[used[0]] = 1;
    len[used[0] == 0 ? 1 : 0] = 1;
    return;
  }
  std::stable_sort(used.begin(), used.end(), [&](int a, int b) { return freq[a] < freq[b]; });
  const int m = static_cast<int>(used.size());
  std::vector<uint64_t> w(2 * m - 1);
  std::vector<int> parent(2 * m - 1, -1), depth(2 * m - 1, 0);
  for (int k = 0; k < m; ++k) w[k] = freq[used[k]];
  int leaf = 0, inner = m;
  auto pick = [&](int next) { return leaf < m && (inner >= next || w[leaf] <= w[inner]) ? leaf++ : inner++; };
  for (int next = m; next < 2 * m - 1; ++next) {
    const int a = pick(next), b = pick(next);
    w[next] = w[a] + w[b];
    parent[a] = parent[b] = next;
  }
  for (int k = 2 * m - 3; k >= 0; --k) depth[k] = depth[parent[k]] + 1;
  std::vector<int> lengths(depth.begin(), depth.begin() + m);  // by increasing frequency
  if (*std::max_element(lengths.begin(), lengths.end()) > limit) {
    for (int& l : lengths) l = std::min(l, limit);
    auto kraft = [&] {  // sum of 2^(limit - length): 2^limit for a complete code
      uint64_t k = 0;
      for (int l : lengths) k += uint64_t(1) << (limit - l);
      return k;
    };
    const uint64_t full = uint64_t(1) << limit;
    uint64_t k = kraft();
    while (k > full) {  // over-full: lengthen the deepest code shorter than the limit
      int best = -1;
      for (int q = 0; q < m; ++q)
        if (lengths[q] < limit && (best < 0 || lengths[q] > lengths[best])) best = q;
      k -= uint64_t(1) << (limit - lengths[best] - 1);
      ++lengths[best];
    }
    while (k < full) {  // room left: shorten the deepest code that fits (k stays a multiple of its step)
      int best = -1;
      for (int q = 0; q < m; ++q)
        if (lengths[q] > 1 && k + (uint64_t(1) << (limit - lengths[q])) <= full &&
            (best < 0 || lengths[q] > lengths[best]))
          best = q;
      k += uint64_t(1) << (limit - lengths[best]);
      --lengths[best];
    }
    std::sort(lengths.begin(), lengths.end(), std::greater<int>());  // the longest to the rarest
  }
  for (int k = 0; k < m; ++k) len[used[k]] = static_cast<uint8_t>(lengths[k]);
}

// Canonical codes from lengths (RFC 1951 3.2.2), bit-reversed: deflate sends a code's first bit first.
void canonical_codes(const uint8_t* len, int n, uint16_t* code) {
  int count[kMaxBits + 1] = {};
  for (int s = 0; s < n; ++s) ++count[len[s]];
  count[0] = 0;
  int next[kMaxBits + 2] = {};
  for (int bits = 1, c = 0; bits <= kMaxBits; ++bits) {
    c = (c + count[bits - 1]) << 1;
    next[bits] = c;
  }
  for (int s = 0; s < n; ++s) {
    if (!len[s]) {
      code[s] = 0;
      continue;
    }
    const int c = next[len[s]]++;
    int r = 0;
    for (int b = 0; b < len[s]; ++b) r |= ((c >> b) & 1) << (len[s] - 1 - b);
    code[s] = static_cast<uint16_t>(r);
  }
}

// Bit Writer: least significant bit first; a word goes out whenever 32 bits have gathered.
struct BitWriter {
  uint8_t* out;
  uint64_t bits = 0;  // pending bits, the oldest lowest
  int count = 0;      // how many

  // n <= 32 bits of v.
  inline void put(uint64_t v, int n) {
    bits |= v << count;
    count += n;
    if (count >= 32) {
      const uint32_t word = static_cast<uint32_t>(bits);
      std::memcpy(out, &word, 4);
      out += 4;
      bits >>= 32;
      count -= 32;
    }
  }
  void flush() {  // the last partial byte padded with zeros
    while (count > 0) {
      *out++ = static_cast<uint8_t>(bits);
      bits >>= 8;
      count -= 8;
    }
    bits = 0;
    count = 0;
  }
};

// Code-length Runs: the literal/length and distance code lengths as the code-length alphabet sends
// them (0..15 as they are, 16 = the previous length 3..6 times, 17 = 3..10 zeros, 18 = 11..138 zeros).
struct CodeLengthItem {
  uint8_t symbol, extra_bits, extra;
};

void code_length_runs(const uint8_t* lengths, int n, std::vector<CodeLengthItem>& items) {
  items.clear();
  for (int i = 0; i < n;) {
    const uint8_t v = lengths[i];
    int run = 1;
    while (i + run < n && lengths[i + run] == v) ++run;
    i += run;
    if (v == 0) {
      while (run >= 11) {
        const int r = std::min(run, 138);
        items.push_back({18, 7, static_cast<uint8_t>(r - 11)});
        run -= r;
      }
      if (run >= 3) {
        items.push_back({17, 3, static_cast<uint8_t>(run - 3)});
        run = 0;
      }
      for (; run > 0; --run) items.push_back({0, 0, 0});
    } else {
      items.push_back({v, 0, 0});
      --run;
      while (run >= 3) {
        const int r = std::min(run, 6);
        items.push_back({16, 2, static_cast<uint8_t>(r - 3)});
        run -= r;
      }
      for (; run > 0; --run) items.push_back({v, 0, 0});
    }
  }
}

void put_be32(uint8_t* p, uint32_t v) {
  p[0] = static_cast<uint8_t>(v >> 24);
  p[1] = static_cast<uint8_t>(v >> 16);
  p[2] = static_cast<uint8_t>(v >> 8);
  p[3] = static_cast<uint8_t>(v);
}

}  // namespace

size_t zlib_runs_bound(size_t n) {
  // zlib header 2 + block header < 400 + at most one 15-bit code per input byte + the end + Adler-32 4,
  // and the bit writer's last word stored whole.
  return 2 + 400 + (n * kMaxBits + 7) / 8 + 8 + 4 + 8;
}

size_t zlib_compress_runs(const uint8_t* in, size_t n, uint8_t* out) {
  thread_local std::vector<Segment> segments;
  scan(in, n, segments);
  const auto& lengths_table = length_codes();

  // Histogram: literals (four tables, so that equal neighbours do not wait on each other), matches.
  uint32_t lit4[4][256] = {};
  uint32_t freq[kLitLenSymbols] = {};
  for (const Segment& s : segments) {
    const uint8_t* p = in + s.literals_at;
    size_t k = 0;
    for (; k + 4 <= s.literals; k += 4) ++lit4[0][p[k]], ++lit4[1][p[k + 1]], ++lit4[2][p[k + 2]], ++lit4[3][p[k + 3]];
    for (; k < s.literals; ++k) ++lit4[0][p[k]];
    if (s.zeros) {
      ++freq[0];
      freq[0] += static_cast<uint32_t>(split_run(s.zeros - 1, [&](size_t len) { ++freq[lengths_table[len].symbol]; }));
    }
  }
  for (int b = 0; b < 256; ++b) freq[b] += lit4[0][b] + lit4[1][b] + lit4[2][b] + lit4[3][b];
  freq[kEndOfBlock] = 1;

  uint8_t lit_len[kLitLenSymbols];
  uint16_t lit_code[kLitLenSymbols];
  huffman_lengths(freq, kLitLenSymbols, kMaxBits, lit_len);
  canonical_codes(lit_len, kLitLenSymbols, lit_code);
  // Distances: only 1 (code 0) is used; codes 0 and 1 of one bit each make a complete code.
  const uint8_t dist_len[2] = {1, 1};
  int n_lit = kLitLenSymbols;
  while (n_lit > 257 && lit_len[n_lit - 1] == 0) --n_lit;
  constexpr int n_dist = 2;

  // The code lengths, run-length coded, and the code that sends them.
  uint8_t all_lengths[kLitLenSymbols + n_dist];
  std::memcpy(all_lengths, lit_len, n_lit);
  std::memcpy(all_lengths + n_lit, dist_len, n_dist);
  thread_local std::vector<CodeLengthItem> items;
  code_length_runs(all_lengths, n_lit + n_dist, items);
  uint32_t cl_freq[19] = {};
  for (const CodeLengthItem& it : items) ++cl_freq[it.symbol];
  uint8_t cl_len[19];
  uint16_t cl_code[19];
  huffman_lengths(cl_freq, 19, kMaxCodeLengthBits, cl_len);
  canonical_codes(cl_len, 19, cl_code);
  int n_cl = 19;
  while (n_cl > 4 && cl_len[kCodeLengthOrder[n_cl - 1]] == 0) --n_cl;

  // zlib header: deflate with a 32 KiB window, fastest level; the check bits make 0x7801 a multiple of 31.
  out[0] = 0x78;
  out[1] = 0x01;
  BitWriter bw{out + 2};
  bw.put(1, 1);  // BFINAL: the only block
  bw.put(2, 2);  // BTYPE 2: dynamic Huffman codes
  bw.put(static_cast<uint64_t>(n_lit - 257), 5);
  bw.put(static_cast<uint64_t>(n_dist - 1), 5);
  bw.put(static_cast<uint64_t>(n_cl - 4), 4);
  for (int k = 0; k < n_cl; ++k) bw.put(cl_len[kCodeLengthOrder[k]], 3);
  for (const CodeLengthItem& it : items) {
    bw.put(cl_code[it.symbol], cl_len[it.symbol]);
    if (it.extra_bits) bw.put(it.extra, it.extra_bits);
  }

  // The data: two literals per put (at most 30 bits), then the run.
  const uint64_t zero_code = lit_code[0];
  const int zero_len = lit_len[0];
  for (const Segment& s : segments) {
    const uint8_t* p = in + s.literals_at;
    size_t k = 0;
    for (; k + 2 <= s.literals; k += 2) {
      const uint8_t a = p[k], b = p[k + 1];
      bw.put(uint64_t(lit_code[a]) | (uint64_t(lit_code[b]) << lit_len[a]), lit_len[a] + lit_len[b]);
    }
    if (k < s.literals) bw.put(lit_code[p[k]], lit_len[p[k]]);
    if (s.zeros) {
      bw.put(zero_code, zero_len);
      const size_t left = split_run(s.zeros - 1, [&](size_t len) {
        const LengthCode& c = lengths_table[len];
        bw.put(lit_code[c.symbol], lit_len[c.symbol]);
        if (c.extra_bits) bw.put(c.extra, c.extra_bits);
        bw.put(0, dist_len[0]);  // distance code 0: distance 1, no extra bits
      });
      for (size_t z = 0; z < left; ++z) bw.put(zero_code, zero_len);
    }
  }
  bw.put(lit_code[kEndOfBlock], lit_len[kEndOfBlock]);
  bw.flush();
  put_be32(bw.out, libdeflate_adler32(1, in, n));
  return static_cast<size_t>(bw.out + 4 - out);
}

}  // namespace sw
