// mpi_comm_check.cpp: run under mpirun -np P. MpiComm must give what LoopbackComm gives, and the
// compositors must reproduce the serial renderer across real processes.
//
// 1. A battery of collectives and point-to-point calls (broadcast,
//    broadcast_idle, same_host, gatherv, alltoallv, sendrecv, send/recv,
//    allreduce, split, bytes_sent) records a transcript of everything each
//    rank received. Every MPI rank also runs the
//    battery on P loopback threads and compares its own rank's transcripts.
//    The battery runs twice: with the default message limit and with a
//    1000-byte limit, which forces the chunked point-to-point paths and the
//    collectives' fallbacks (the paths beyond 2 GiB).
// 2. Waits hold no core: while the last rank is 250 ms late, every other rank
//    waiting for it in a broadcast, gatherv, allreduce, barrier or receive
//    uses under a fifth of its wall time in CPU (Open MPI's own waits poll), and
//    on one host the late rank's wake-up ends at least one of its sleeps (in one of three tries).
// 3. Every partition method with every strategy that supports it renders a
//    phantom at P = size; rank 0 compares with the serial renderer (bit for bit
//    for the merge methods, 1e-6 otherwise).
// Exit status 0 on every rank when everything matched.
#include <chrono>
#include <cstdio>
#include <ctime>
#include <string>
#include <thread>
#include <vector>

#include "comm/loopback_comm.h"
#include "comm/mpi_comm.h"
#include "mpi/parallel_scene.h"
#include "phantoms.h"

namespace sw {
namespace {

std::vector<uint8_t> pattern(int a, int b, size_t n) {
  std::vector<uint8_t> v(n);
  for (size_t i = 0; i < n; ++i) v[i] = uint8_t(a * 29 + b * 13 + i * 7);
  return v;
}

// Transcript Definition: everything a rank received, length-prefixed.
struct Transcript {
  std::vector<uint8_t> bytes;  // records back to back
  void add(const void* p, size_t n) {
    uint64_t len = n;
    const uint8_t* l = reinterpret_cast<const uint8_t*>(&len);
    bytes.insert(bytes.end(), l, l + sizeof(len));
    const uint8_t* q = static_cast<const uint8_t*>(p);
    bytes.insert(bytes.end(), q, q + n);
  }
  void add(const std::vector<uint8_t>& v) { add(v.data(), v.size()); }
  template <class T>
  void value(T x) {
    add(&x, sizeof(x));
  }
};

std::vector<uint8_t> battery(Communicator& c) {
  Transcript t;
  const int me = c.rank(), P = c.size();
  t.value(me);
  t.value(P);
  // broadcast from every root, sizes around the 1000-byte test limit
  for (int root = 0; root < P; ++root) {
    std::vector<uint8_t> b = me == root ? pattern(root, 1, 50 + 700 * root) : pattern(0, 0, 3);
    c.broadcast(b, root);
    t.add(b);
  }
  // the idle-friendly broadcast without a wake signal (MPI: the size by a
  // polled nonblocking broadcast), from every root, sizes around the test limit
  for (int root = 0; root < P; ++root) {
    std::vector<uint8_t> b = me == root ? pattern(root, 2, 30 + 900 * root) : pattern(0, 0, 5);
    c.broadcast_idle(b, root, IdleWait{nullptr, 50});
    t.add(b);
  }
  // true under loopback; under mpirun too, since the tests run on one host
  t.value(c.same_host());
  // gatherv to every root; some ranks contribute nothing
  for (int root = 0; root < P; ++root) {
    std::vector<uint8_t> mine = pattern(me, root, (me * 370 + root * 110) % 1300), all;
    std::vector<size_t> counts;
    c.gatherv(mine.data(), mine.size(), root, all, counts);
    t.add(all);
    for (size_t n : counts) t.value(uint64_t(n));
  }
  // alltoallv with empty and multi-chunk blocks
  {
    std::vector<size_t> sc(P);
    std::vector<uint8_t> send, recv;
    for (int d = 0; d < P; ++d) {
      sc[d] = ((me + 1) * (d + 2) * 211) % 1500;
      if ((me + d) % 3 == 0) sc[d] = 0;
      auto p = pattern(me, d, sc[d]);
      send.insert(send.end(), p.begin(), p.end());
    }
    std::vector<size_t> rc;
    c.alltoallv(send.data(), sc, recv, rc);
    t.add(recv);
    for (size_t n : rc) t.value(uint64_t(n));
  }
  // sendrecv around the ring, sizes at the chunk edges (1000 = exactly one chunk)
  for (size_t n : {size_t(0), size_t(1), size_t(999), size_t(1000), size_t(1001), size_t(2000), size_t(3500)}) {
    std::vector<uint8_t> out = pattern(me, int(n), n), in;
    c.sendrecv(out.data(), out.size(), (me + 1) % P, 11, in, (me + P - 1) % P, 11);
    t.add(in);
  }
  // send / recv: two small messages received in the other tag order
  {
    std::vector<uint8_t> a = pattern(me, 7, 40), b = pattern(me, 8, 60), in;
    c.send(a.data(), a.size(), (me + 2) % P, 7);
    c.send(b.data(), b.size(), (me + 2) % P, 8);
    c.recv(in, (me + P - 2) % P, 8);
    t.add(in);
    c.recv(in, (me + P - 2) % P, 7);
    t.add(in);
  }
  // reductions
  {
    double d[3] = {me * 1.5, -me * 0.25, 1.0 / (me + 1)};
    for (ReduceOp op : {ReduceOp::min, ReduceOp::max, ReduceOp::sum}) {
      double x[3] = {d[0], d[1], d[2]};
      c.allreduce(x, 3, op);
      t.add(x, sizeof(x));
      int64_t y[2] = {int64_t(me) * 1000000007LL, -int64_t(me)};
      c.allreduce(y, 2, op);
      t.add(y, sizeof(y));
    }
  }
  // split into two colors, keys reversing the order
  {
    auto sub = c.split(me % 2, -me);
    t.value(sub->rank());
    t.value(sub->size());
    std::vector<uint8_t> mine = pattern(me, 3, 10 * (me + 1)), all;
    std::vector<size_t> counts;
    sub->gatherv(mine.data(), mine.size(), 0, all, counts);
    t.add(all);
    t.value(sub->allreduce(int64_t(me), ReduceOp::sum));
    t.value(sub->bytes_sent());
  }
  c.barrier();
  t.value(c.bytes_sent());
  return t.bytes;
}

double thread_cpu_s() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

// Each wait for a late rank (the last) costs the waiting ranks under a fifth of their wall time in CPU.
int quiet_wait_check(Communicator& c) {
  const int P = c.size(), me = c.rank(), late = P - 1;
  if (P == 1) return 0;
  int failures = 0;
  const bool same_host = c.same_host();  // the quiet waits and their wake-ups are for ranks of one host
  // Whether this rank waits for the late one in `what` (the receive: only rank 0 does).
  auto waits = [&](const char* what) { return me != late && (std::string(what) != "recv" || me == 0); };
  // The wake-up is looked for in up to kAttempts waits: on a loaded host the waiter may be off its core,
  // between two sleeps, when the late rank posts (CI failed it once while a build ran beside it). Every rank
  // runs the same attempts: whether to try again is agreed by an allreduce after each, outside the timing.
  constexpr int kAttempts = 3;
  auto timed = [&](const char* what, auto&& call) {
    for (int attempt = 1;; ++attempt) {
      c.barrier();
      const auto w0 = std::chrono::steady_clock::now();
      const double c0 = thread_cpu_s();
      const uint64_t woken0 = MpiComm::wakes_by_peers();
      if (me == late) std::this_thread::sleep_for(std::chrono::milliseconds(250));
      call();
      const uint64_t woken = MpiComm::wakes_by_peers() - woken0;
      const double cpu = thread_cpu_s() - c0;
      const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - w0).count();
      bool unwoken = false;
      if (me != late && wall < 0.2) {
        ++failures;
        std::fprintf(stderr, "mpi_comm_check rank %d/%d: %s returned after %.3f s, before the late rank came\n", me,
                     P, what, wall);
      } else if (me != late && cpu > 0.2 * wall) {
        ++failures;
        std::fprintf(stderr, "mpi_comm_check rank %d/%d: waiting in %s used %.0f ms of CPU in %.0f ms\n", me, P,
                     what, 1e3 * cpu, 1e3 * wall);
      } else if (same_host && waits(what) && woken == 0) {
        unwoken = true;  // the late rank's post wakes a sleeper at once (mpi_comm.cpp nudge_peers), not its sleep's end
      }
      const bool again = c.allreduce(int64_t(unwoken), ReduceOp::max) > 0;
      if (!again) return;
      if (attempt == kAttempts) {
        if (unwoken) {
          ++failures;
          std::fprintf(stderr, "mpi_comm_check rank %d/%d: no wait in %s was ended by the late rank's wake-up (%d tries)\n",
                       me, P, what, kAttempts);
        }
        return;
      }
    }
  };
  std::vector<uint8_t> bytes = pattern(me, 2, 100000), got;
  std::vector<size_t> counts;
  timed("broadcast", [&] { c.broadcast(bytes, late); });
  timed("gatherv", [&] { c.gatherv(bytes.data(), bytes.size(), 0, got, counts); });
  timed("allreduce", [&] { (void)c.allreduce(double(me), ReduceOp::sum); });
  timed("barrier", [&] { c.barrier(); });
  timed("recv", [&] {
    if (me == late) c.send(bytes.data(), bytes.size(), 0, 7);
    else if (me == 0) c.recv(got, late, 7);
    else std::this_thread::sleep_for(std::chrono::milliseconds(250));  // not waiting on anyone: keeps the pace
  });
  return failures;
}

// Every method x every supported strategy at P = size, compared with the serial renderer on rank 0.
int composite_check(Communicator& comm) {
  const int P = comm.size();
  int failures = 0;
  auto vol = std::make_shared<const Volume>(test::make_blobs(29, 23, 17, Vec3{1.0, 1.2, 1.7}));
  // composite unshaded and shaded, then the projections (render/blend.h: mip and minip merge by max, bitwise),
  // then composite shaded with a crop box and two clip planes (render/crop_clip.h).
  for (int variant = 0; variant < 6; ++variant) {
    const bool shaded = variant == 1 || variant == 5;
    const BlendMode blend = variant < 2 || variant == 5 ? BlendMode::composite : static_cast<BlendMode>(variant - 1);
    test::Scene scene(vol, test::ramp_tf(true, shaded));
    RenderOptions ro;
    ro.blend = blend;
    if (variant == 5) {
      ro.crop.min = {0.1, 0, 0.15};
      ro.crop.max = {0.85, 0.7, 1};
      ro.clip_planes = {{{0.6, -0.4, 0.5}, 2}, {{0, 0, -1}, 5}};
      scene.table.region = VoxelRegion(vol->dims, vol->spacing, ro.crop, ro.clip_planes);
    }
    ModuleRenderOptions mo;
    mo.blend = blend;
    for (double az : {35.0, 200.0}) {
      View view;
      view.azimuth = az;
      view.elevation = az > 100 ? -40 : 25;
      view.roll = 10;
      view.width = 64;
      view.height = 56;
      view.zoom = 1.2;
      Image serial = comm.rank() == 0 ? test::serial_image(scene, view, ro) : Image{};
      for (const std::string& method : partition_method_names()) {
        test::Frame fr = test::make_frame(scene, view, method, P);
        if (is_projection(blend)) build_projection_tables(blend, scene.table, &fr.tables);
        test::RankState st;
        st.ctx.projection = Projection{blend, &scene.table, 0};
        test::render_module_of(comm, scene, fr, st, mo);
        for (const std::string& name : composite_strategy_names()) {
          if (!composite_strategy_exact(name)) continue;  // not exact by design; measured elsewhere
          CompositeStrategy s = CompositeStrategy::create(name);
          if (!s.supports(fr.partition.compositing)) continue;
          test::composite_with(comm, fr, s, st);
          if (comm.rank() != 0) continue;
          const double d = test::max_abs_diff(st.ctx.image, serial);
          const bool exact = test::merges_exactly(fr.partition) || blend == BlendMode::mip || blend == BlendMode::minip;
          const bool ok = exact ? test::bit_equal(st.ctx.image, serial) : d <= (blend == BlendMode::average ? 4e-5 : 1e-6);
          if (!ok) {
            ++failures;
            std::fprintf(stderr, "mpi_comm_check P=%d: %s / %s (az %.0f%s%s, blend %s): max diff %.3g%s\n", P,
                         method.c_str(), name.c_str(), az, shaded ? ", shaded" : "", variant == 5 ? ", cropped and clipped" : "",
                         blend_mode_name(blend), d,
                         exact ? " (must be 0)" : "");
          }
        }
      }
    }
  }
  return failures;
}

}  // namespace
}  // namespace sw

int main(int argc, char** argv) {
  using namespace sw;
  MpiSession session(&argc, &argv);
  int failures = 0;
  int P = 1, me = 0;
  {
    auto world = MpiComm::world();
    P = world->size();
    me = world->rank();
    try {
      std::vector<uint8_t> mpi_default = battery(*world);
      world->set_message_limit(1000);
      std::vector<uint8_t> mpi_small = battery(*world);
      world->set_message_limit(kMpiChunkBytes);
      std::vector<uint8_t> loop_default, loop_small;
      run_loopback(P, [&](Communicator& c) {
        std::vector<uint8_t> a = battery(c);
        std::vector<uint8_t> b = battery(c);
        if (c.rank() == me) {
          loop_default = std::move(a);
          loop_small = std::move(b);
        }
      });
      if (mpi_default != loop_default) {
        ++failures;
        std::fprintf(stderr, "mpi_comm_check rank %d/%d: collectives differ from loopback\n", me, P);
      }
      if (mpi_small != loop_small) {
        ++failures;
        std::fprintf(stderr, "mpi_comm_check rank %d/%d: chunked paths (1000-byte limit) differ from loopback\n", me,
                     P);
      }
      failures += quiet_wait_check(*world);
      failures += composite_check(*world);
    } catch (const std::exception& e) {
      ++failures;
      std::fprintf(stderr, "mpi_comm_check rank %d/%d: %s\n", me, P, e.what());
    }
    int64_t all = world->allreduce(int64_t(failures), ReduceOp::sum);
    if (me == 0) std::printf("mpi_comm_check P=%d: %s (%lld failures)\n", P, all ? "FAILED" : "ok", (long long)all);
    failures = int(all);
  }
  return failures ? 1 : 0;
}
