// pingpong.cpp: MPI ping-pong between ranks 0 and 1 through the project's Communicator (comm/mpi_comm.h,
// the same send/recv the compositors use), to calibrate the network model T(b) = Ts + b Tp
// (Lin-Yang-Chung sec. 3.3: Ts start-up time, Tp time per byte).
//
// For each message size b (0 B .. --max-bytes, powers of two), --rounds round trips after a warm-up;
// one-way time = round trip / 2, median over --repeats batches. Ts and Tp are a least-squares fit of
// the one-way times (every size weighted by 1/T so small and large messages count alike);
// Ts is also reported as the 0-byte one-way time. Writes --json; rank 0 prints a table.
// Run: mpirun -np 2 [--mca btl self,vader | self,tcp ...] pingpong --json out.json
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "comm/mpi_comm.h"

namespace {

double now_s() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

}  // namespace

int main(int argc, char** argv) {
  sw::MpiSession session(&argc, &argv);
  std::unique_ptr<sw::MpiComm> comm = sw::MpiComm::world();
  std::string json_path, label = "unnamed";
  int rounds = 50, repeats = 7;
  size_t max_bytes = size_t(4) << 20;
  CLI::App app{"MPI ping-pong: start-up time and time per byte"};
  app.add_option("--json", json_path, "output JSON (rank 0)");
  app.add_option("--label", label, "name of the link in the JSON (loopback, veth, ...)");
  app.add_option("--rounds", rounds, "round trips per batch")->check(CLI::Range(1, 100000));
  app.add_option("--repeats", repeats, "batches per size (median)")->check(CLI::Range(1, 1000));
  app.add_option("--max-bytes", max_bytes, "largest message")->check(CLI::Range(size_t(1), size_t(1) << 30));
  CLI11_PARSE(app, argc, argv);
  if (comm->size() < 2) {
    std::fprintf(stderr, "pingpong: needs 2 ranks (got %d)\n", comm->size());
    return 2;
  }
  const int me = comm->rank();
  std::vector<size_t> sizes{0};
  for (size_t b = 1; b <= max_bytes; b *= 2) sizes.push_back(b);
  std::vector<uint8_t> buf(max_bytes, 0x5a), in;
  std::vector<double> one_way;  // seconds per size
  for (size_t b : sizes) {
    std::vector<double> batches;
    const int r = b >= (size_t(1) << 20) ? std::max(5, rounds / 5) : rounds;  // large messages: fewer rounds
    for (int rep = -1; rep < repeats; ++rep) {  // rep -1: warm-up
      const double t0 = now_s();
      for (int i = 0; i < r; ++i) {
        if (me == 0) {
          comm->send(buf.data(), b, 1, 1);
          comm->recv(in, 1, 2);
        } else if (me == 1) {
          comm->recv(in, 0, 1);
          comm->send(buf.data(), b, 0, 2);
        }
      }
      if (rep >= 0) batches.push_back((now_s() - t0) / (2.0 * r));
    }
    one_way.push_back(median(batches));
  }
  if (me != 0) return 0;
  // Weighted least squares of t = Ts + b Tp, weights 1/t^2 (relative error).
  double sw_ = 0, sb = 0, st = 0, sbb = 0, sbt = 0;
  for (size_t n = 0; n < sizes.size(); ++n) {
    const double w = 1.0 / (one_way[n] * one_way[n]), b = double(sizes[n]), t = one_way[n];
    sw_ += w, sb += w * b, st += w * t, sbb += w * b * b, sbt += w * b * t;
  }
  const double tp = (sw_ * sbt - sb * st) / (sw_ * sbb - sb * sb);
  const double ts = (st - tp * sb) / sw_;
  nlohmann::json points = nlohmann::json::array();
  std::printf("%-10s %12s %12s\n", "bytes", "one-way us", "MB/s");
  for (size_t n = 0; n < sizes.size(); ++n) {
    std::printf("%-10zu %12.2f %12.1f\n", sizes[n], 1e6 * one_way[n], sizes[n] / one_way[n] / 1e6);
    points.push_back({{"bytes", sizes[n]}, {"one_way_s", one_way[n]}});
  }
  std::printf("%s: Ts = %.2f us (fit), %.2f us (0 bytes); Tp = %.3f ns/byte (%.0f MB/s)\n", label.c_str(), 1e6 * ts,
              1e6 * one_way[0], 1e9 * tp, 1e-6 / tp);
  nlohmann::json out = {{"label", label},
                        {"host0", comm->host_name()},
                        {"rounds", rounds},
                        {"repeats", repeats},
                        {"ts_s", ts},
                        {"ts_zero_bytes_s", one_way[0]},
                        {"tp_s_per_byte", tp},
                        {"points", points}};
  if (!json_path.empty()) std::ofstream(json_path) << out.dump(2) << "\n";
  return 0;
}
