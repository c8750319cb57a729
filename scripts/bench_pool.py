#!/usr/bin/env python3
"""bench_pool.py: the rank pool's benchmark (frames per second, stage times, memory per rank, idle cost).

For every rank count P it starts `mpirun -np P swpool` on ipc:///tmp/sw-bench-P.sock, talks the wire
protocol (proto/README.md) over a zmq DEALER socket, and measures:

1. Orbits: for each data set (engine with preset "engine", mrbrain with preset "mr-brain"), image
   size (256, 512) and method (slice, volume, sheared, 1d, 2d, 1d-balanced, 2d-balanced), a
   `--views`-view orbit (azimuth 0, 10, ..., 350 for 36; elevation 20), format raw, run twice
   (`--repeats`); the run with the lower median round trip is kept, both are recorded (noise).
   Per run: client round trip per frame, the reply's timings_ms (repartition, render, warp,
   composite, encode, total), repartitioned / bytes_moved per frame, partition case and principal
   axis, per-rank render times. fps_orbit = frames / sum of round trips (repartitions included);
   fps_median = 1000 / median round trip (a typical frame). One png orbit (1d-balanced) per
   P / data set / size for reference.
2. Memory: VmHWM and VmRSS of every swpool rank (children of mpirun, rank from
   OMPI_COMM_WORLD_RANK) right after start, after each data set's orbits, against the volume's
   size / P.
3. Idle cost (P = `--idle-ranks`): load + one render, then `--idle-s` seconds of sleep while the
   utime+stime of all swpool processes (and of mpirun) is read from /proc/PID/stat; then the first
   request after the idle period against the median of the next 10 identical requests. Repeated
   `--idle-rounds` times.

Writes results/bench/pool.json (everything), results/bench/pool.md (tables) and
results/bench/pool_scaling.png (fps against P per method, one panel per data set / size).

Usage: .venv/bin/python scripts/bench_pool.py [--swpool build-bench/bin/swpool]
       [--data-dir /work/shared/data] [--ranks 1,2,4,8] [--views 36] [--views-max-p 8:18]
       [--sizes 256,512] [--methods ...] [--repeats 2] [--idle-s 20] [--idle-rounds 3]
Needs pyzmq, numpy, matplotlib (the repository's .venv). Open MPI as root: the script sets
OMPI_ALLOW_RUN_AS_ROOT(_CONFIRM); beyond the machine's cores it passes --oversubscribe (always).
"""
import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import time

import zmq

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "server"))
from app.names import PARTITION_METHODS  # noqa: E402
DATASETS = [("engine", "engine"), ("mrbrain", "mr-brain")]  # (data set, transfer-function preset)
STAGES = ["repartition", "render", "warp", "composite", "encode", "total"]
CLK_TCK = os.sysconf("SC_CLK_TCK")


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def loadavg():
    with open("/proc/loadavg") as f:
        return [float(x) for x in f.read().split()[:3]]


def host_ticks():
    """The host's CPU ticks since boot (/proc/stat's first line): user nice system idle iowait irq softirq
    steal, or None. Steal is CPU time the hypervisor gave to other machines while this one wanted it, which no
    load average shows."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    return [int(x) for x in fields[1:9]]


def steal_share(before, after):
    """Steal as a share of the host's CPU time (idle included) between two host_ticks() readings, or None."""
    if before is None or after is None:
        return None
    total = sum(after) - sum(before)
    return (after[7] - before[7]) / total if total > 0 else None


# ---------------------------------------------------------------- /proc helpers
def proc_stat(pid):
    """(ppid, utime+stime ticks, comm) of pid, or None when it is gone / defunct."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            s = f.read()
    except OSError:
        return None
    comm = s[s.index("(") + 1:s.rindex(")")]
    rest = s[s.rindex(")") + 2:].split()
    if rest[0] == "Z":
        return None
    return int(rest[1]), int(rest[11]) + int(rest[12]), comm


def children(pid):
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            st = proc_stat(int(d))
            if st and st[0] == pid:
                out.append(int(d))
    return out


def rank_of(pid):
    try:
        with open(f"/proc/{pid}/environ", "rb") as f:
            for kv in f.read().split(b"\0"):
                if kv.startswith(b"OMPI_COMM_WORLD_RANK="):
                    return int(kv.split(b"=", 1)[1])
    except OSError:
        pass
    return None


def mem_status(pid):
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                k, _, v = line.partition(":")
                if k in ("VmHWM", "VmRSS", "RssAnon", "RssFile", "RssShmem"):
                    out[k] = int(v.split()[0]) * 1024  # kB -> bytes
                elif k == "Cpus_allowed_list":
                    out[k] = v.strip()
    except OSError:
        return None
    return out


# ---------------------------------------------------------------- the pool
class Pool:
    def __init__(self, swpool, data_dir, ranks, idle_sleep_us=None, extra_args=(), tag=""):
        self.ranks = ranks
        self.endpoint = f"ipc:///tmp/sw-bench-{ranks}{tag}.sock"  # tag: two pools of the same P side by side
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
        cmd = ["mpirun", "-np", str(ranks), "--oversubscribe", "--mca", "pml", "ob1", "--mca", "btl", "self,vader",
               swpool, "--endpoint", self.endpoint, "--data-dir", data_dir]
        if idle_sleep_us:
            cmd += ["--idle-sleep-us", str(idle_sleep_us)]
        cmd += list(extra_args)
        self.cmd = cmd
        t0 = time.perf_counter()
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(self.endpoint)
        self.next_id = 0
        try:
            self.request({"type": "ping"}, timeout_s=60)
        except Exception:
            self.proc.kill()
            self.proc.wait(5)
            raise
        self.startup_s = time.perf_counter() - t0
        # Ranks: swpool children of mpirun.
        deadline = time.time() + 10
        while True:
            pids = [p for p in children(self.proc.pid) if (proc_stat(p) or (0, 0, ""))[2] == "swpool"]
            if len(pids) == ranks or time.time() > deadline:
                break
            time.sleep(0.05)
        self.rank_pids = sorted(pids, key=lambda p: (rank_of(p) is None, rank_of(p), p))
        if len(self.rank_pids) != ranks:
            raise RuntimeError(f"found {len(self.rank_pids)} swpool children of mpirun, expected {ranks}")

    def request(self, header, timeout_s=300):
        self.next_id += 1
        h = dict({"v": 1, "id": self.next_id}, **header)
        t0 = time.perf_counter()
        self.sock.send_multipart([b"", json.dumps(h).encode()])
        if not self.sock.poll(int(timeout_s * 1000)):
            raise RuntimeError(f"no reply within {timeout_s} s to {h}")
        frames = self.sock.recv_multipart()
        rt = (time.perf_counter() - t0) * 1e3
        reply = json.loads(frames[1])
        if reply.get("id") != h["id"]:
            raise RuntimeError(f"reply id {reply.get('id')} != {h['id']}")
        if not reply.get("ok"):
            raise RuntimeError(f"error reply {reply} to {h}")
        return reply, (frames[2] if len(frames) > 2 else b""), rt

    def cpu_ticks(self):
        """utime+stime ticks per swpool rank and of mpirun."""
        ranks = [(proc_stat(p) or (0, 0, ""))[1] for p in self.rank_pids]
        return ranks, (proc_stat(self.proc.pid) or (0, 0, ""))[1]

    def memory(self):
        return [dict(rank=rank_of(p), pid=p, **(mem_status(p) or {})) for p in self.rank_pids]

    def stop(self):
        if self.proc.poll() is None:
            try:
                self.request({"type": "shutdown"}, timeout_s=10)
            except Exception as e:  # noqa: BLE001
                log("shutdown request failed:", e)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                log("pool still alive 5 s after shutdown: SIGTERM to mpirun", self.proc.pid)
                self.proc.send_signal(signal.SIGTERM)
                try:
                    self.proc.wait(5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(5)
        self.sock.close(0)
        self.ctx.term()
        return self.proc.returncode


# ---------------------------------------------------------------- one orbit
def render_header(dataset, preset, az, el, size, method, fmt, ert):
    return {"type": "render", "dataset": dataset, "view": {"azimuth": az, "elevation": el, "roll": 0, "zoom": 1},
            "width": size, "height": size, "transfer_function": preset, "method": method,
            "quality": {"ert": ert, "min_opacity": 0.0, "mode": "still"}, "background": None, "format": fmt}


def orbit(pool, dataset, preset, size, method, fmt, views, el, ert):
    frames = []
    t0 = time.perf_counter()
    for i in range(views):
        az = round(360.0 * i / views, 6)
        rep, payload, rt = pool.request(render_header(dataset, preset, az, el, size, method, fmt, ert))
        tm = rep["timings_ms"]
        rk = rep["ranks"]
        rr = [r["render_ms"] for r in rk]
        frames.append({
            "azimuth": az, "round_trip_ms": rt, "timings_ms": {s: tm[s] for s in STAGES},
            "repartitioned": rep["repartitioned"], "bytes_moved": rep["bytes_moved"],
            "case": rep["partition"]["case"], "principal_axis": rep["partition"]["principal_axis"],
            "grid": rep["partition"]["grid"], "method": rep["partition"]["method"],
            "payload_bytes": len(payload), "voxels_composited": rep["voxels_composited"],
            "rank_render_ms": rr, "rank_repartition_ms": [r.get("repartition_ms") for r in rk],
            "rank_voxels": [r["voxels"] for r in rk], "rank_bytes_sent": [r["bytes_sent"] for r in rk],
            "render_imbalance": (max(rr) / (sum(rr) / len(rr))) if sum(rr) > 0 else None,
        })
    wall = time.perf_counter() - t0
    return summarize(frames, wall)


def summarize(frames, wall_s):
    rts = [f["round_trip_ms"] for f in frames]
    for f in frames:
        f["timings_ms"]["round_trip"] = f["round_trip_ms"]
    rep = [f for f in frames if f["repartitioned"]]
    s = {
        "views": len(frames), "wall_s": wall_s,
        "fps_orbit": len(frames) / (sum(rts) / 1e3),
        "fps_median": 1e3 / median(rts),
        "median_ms": {s: median([f["timings_ms"][s] for f in frames]) for s in STAGES},
        "median_round_trip_ms": median(rts),
        "median_overhead_ms": median([f["round_trip_ms"] - f["timings_ms"]["total"] for f in frames]),
        "median_ms_no_repartition": {s: median([f["timings_ms"][s] for f in frames if not f["repartitioned"]])
                                     for s in STAGES + ["round_trip"]} if len(rep) < len(frames) else None,
        "repartitions": len(rep),
        "repartition_ms": {"median": median([f["timings_ms"]["repartition"] for f in rep]),
                           "max": max([f["timings_ms"]["repartition"] for f in rep], default=None),
                           "sum": sum(f["timings_ms"]["repartition"] for f in rep)},
        "repartition_bytes": {"median": median([f["bytes_moved"] for f in rep]),
                              "max": max([f["bytes_moved"] for f in rep], default=None),
                              "sum": sum(f["bytes_moved"] for f in rep)},
        "render_imbalance_median": median([f["render_imbalance"] for f in frames]),
        "cases": sorted({str(f["case"]) for f in frames}),
        "grids": sorted({"x".join(map(str, f["grid"])) for f in frames}),
        "frames": frames,
    }
    return s


# ---------------------------------------------------------------- idle cost
def idle_test(pool, dataset, preset, idle_s, rounds, ert):
    hdr = render_header(dataset, preset, 30, 20, 256, "1d-balanced", "raw", ert)
    pool.request({"type": "load", "dataset": dataset})
    pool.request(hdr)
    pool.request(hdr)
    out = []
    for k in range(rounds):
        la0 = loadavg()
        r0, m0 = pool.cpu_ticks()
        t0 = time.perf_counter()
        time.sleep(idle_s)
        r1, m1 = pool.cpu_ticks()
        dt = time.perf_counter() - t0
        per_rank = [100.0 * (b - a) / CLK_TCK / dt for a, b in zip(r0, r1)]
        first, _, first_rt = pool.request(hdr)
        nxt = [pool.request(hdr) for _ in range(10)]
        next_rt = [x[2] for x in nxt]
        # The same with a status request (a broadcast + one allreduce per data set: almost no work, so the
        # wake-up cost is not buried under the render's noise), after a shorter idle period.
        time.sleep(min(5.0, idle_s))
        s_first = pool.request({"type": "status"})[2]
        s_next = [pool.request({"type": "status"})[2] for _ in range(10)]
        rnd = {
            "idle_s": dt, "cpu_percent_of_one_core_total": sum(per_rank), "cpu_percent_per_rank": per_rank,
            "mpirun_cpu_percent": 100.0 * (m1 - m0) / CLK_TCK / dt,
            "first_round_trip_ms": first_rt, "first_total_ms": first["timings_ms"]["total"],
            "first_repartitioned": first["repartitioned"],
            "next10_round_trip_ms": next_rt, "next10_median_ms": median(next_rt),
            "next10_total_median_ms": median([x[0]["timings_ms"]["total"] for x in nxt]),
            "next10_repartitioned": sum(x[0]["repartitioned"] for x in nxt),
            "first_minus_median_ms": first_rt - median(next_rt), "loadavg_before": la0, "loadavg_after": loadavg(),
            "status_probe": {"idle_s": min(5.0, idle_s), "first_ms": s_first, "next10_ms": s_next,
                             "next10_median_ms": median(s_next), "first_minus_median_ms": s_first - median(s_next)},
        }
        log(f"  idle round {k}: cpu {rnd['cpu_percent_of_one_core_total']:.2f}% of one core "
            f"(mpirun {rnd['mpirun_cpu_percent']:.2f}%), first {first_rt:.2f} ms vs median {rnd['next10_median_ms']:.2f} ms; "
            f"status first {s_first:.2f} vs {median(s_next):.2f} ms")
        out.append(rnd)
    return {
        "ranks": pool.ranks, "dataset": dataset, "request": hdr, "rounds": out,
        "cpu_percent_median": median([r["cpu_percent_of_one_core_total"] for r in out]),
        "cpu_percent_max": max(r["cpu_percent_of_one_core_total"] for r in out),
        "first_minus_median_ms_median": median([r["first_minus_median_ms"] for r in out]),
        "first_minus_median_ms_max": max(r["first_minus_median_ms"] for r in out),
        "status_first_minus_median_ms_median": median([r["status_probe"]["first_minus_median_ms"] for r in out]),
        "targets": {"cpu_percent_total": 5.0, "first_request_delta_ms": 2.0},
    }


def run_idle(res, args):
    ds = args.datasets.split(",")[0]
    variants = []
    for us in [int(x) for x in args.idle_sleep_us.split(",")]:
        log(f"== idle test P={args.idle_ranks}, --idle-sleep-us {us}")
        pool = Pool(args.swpool, args.data_dir, args.idle_ranks, idle_sleep_us=us)
        out = None
        try:
            out = idle_test(pool, ds, dict(DATASETS)[ds], args.idle_s, args.idle_rounds, args.ert)
            out["idle_sleep_us"] = us
            out["oversubscribed"] = args.idle_ranks > os.cpu_count()
            out["memory"] = pool.memory()
        finally:
            rc = pool.stop()
            if out is not None:
                out["shutdown_rc"] = rc
        variants.append(out)
    res["idle"] = variants[0]
    res["idle_variants"] = variants[1:]


def build_info(swpool):
    """The binary's build time and the repository's HEAD / dirty state (the binary may include local edits)."""
    def git(*a):
        try:
            return subprocess.run(["git", "-C", ROOT, *a], capture_output=True, text=True, timeout=10).stdout.strip()
        except Exception:  # noqa: BLE001
            return None
    return {"swpool_built": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(os.path.getmtime(swpool))),
            "git_head": git("rev-parse", "--short", "HEAD"),
            "git_dirty_files": len((git("status", "--porcelain", "--untracked-files=no") or "").splitlines())}


# ---------------------------------------------------------------- volume sizes
def volume_info(data_dir, name):
    with open(os.path.join(data_dir, name + ".json")) as f:
        meta = json.load(f)
    nvox = meta["dims"][0] * meta["dims"][1] * meta["dims"][2]
    per = {"uint8": 1, "int8": 1, "uint16": 2, "int16": 2, "float32": 4}.get(meta["dtype"], 4)
    return {"dims": meta["dims"], "dtype": meta["dtype"], "voxels": nvox, "stored_bytes": nvox * per,
            "float32_bytes": nvox * 4, "classes_normals_bytes": nvox * 4}


# ---------------------------------------------------------------- main
def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--swpool", default=os.path.join(ROOT, "build/bin/swpool"))
    ap.add_argument("--data-dir", default="/work/shared/data")
    ap.add_argument("--ranks", default="1,2,4,8")
    ap.add_argument("--sizes", default="256,512")
    ap.add_argument("--methods", default=",".join(PARTITION_METHODS))
    ap.add_argument("--methods-512", default=None, help="methods run at sizes > 256 (default: all)")
    ap.add_argument("--datasets", default=",".join(d for d, _ in DATASETS))
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--views-max-p", default="", help="P:VIEWS, e.g. 8:18 = 18 views when P >= 8")
    ap.add_argument("--elevation", type=float, default=20)
    ap.add_argument("--ert", type=float, default=0.95)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--no-png", action="store_true")
    ap.add_argument("--idle-ranks", type=int, default=4)
    ap.add_argument("--idle-s", type=float, default=20)
    ap.add_argument("--idle-rounds", type=int, default=3)
    ap.add_argument("--no-idle", action="store_true")
    ap.add_argument("--idle-sleep-us", default="500",
                    help="swpool --idle-sleep-us values for the idle test, comma separated; the first is the "
                         "reported one (500 = swpool's default), the others go to idle_variants")
    ap.add_argument("--idle-only", action="store_true",
                    help="run only the idle test and merge it into an existing pool.json")
    ap.add_argument("--built-from", default=None, help="note on the binary's source (e.g. 'git archive <commit>'), stored in pool.json")
    ap.add_argument("--out", default=os.path.join(ROOT, "results/bench"))
    ap.add_argument("--json-only", action="store_true", help="measure and write pool.json only")
    ap.add_argument("--report-only", action="store_true", help="re-write pool.md / pool_scaling.png from pool.json")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    jpath = os.path.join(args.out, "pool.json")
    if args.idle_only:
        with open(jpath) as f:
            res = json.load(f)
        if "idle" in res:
            res.setdefault("idle_previous", []).append({"idle": res["idle"], "idle_variants": res.get("idle_variants", [])})
        t0 = time.perf_counter()
        run_idle(res, args)
        res["idle_elapsed_s"] = time.perf_counter() - t0
        with open(jpath, "w") as f:
            json.dump(res, f, indent=1)
        write_report(res, args.out)
        return
    if args.report_only:
        with open(jpath) as f:
            res = json.load(f)
        write_report(res, args.out)
        return
    ranks = [int(x) for x in args.ranks.split(",")]
    sizes = [int(x) for x in args.sizes.split(",")]
    methods = args.methods.split(",")
    methods_big = args.methods_512.split(",") if args.methods_512 else methods
    presets = dict(DATASETS)
    datasets = [(d, presets[d]) for d in args.datasets.split(",")]
    vmax = {}
    if args.views_max_p:
        p, v = args.views_max_p.split(":")
        vmax = {"min_p": int(p), "views": int(v)}
    ncores = os.cpu_count()
    res = {
        "benchmark": "swpool rank pool", "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": {"cores": ncores, "platform": platform.platform(), "loadavg_start": loadavg()},
        "swpool": os.path.relpath(args.swpool, ROOT), "data_dir": args.data_dir, **build_info(args.swpool), "built_from": args.built_from,
        "settings": {"ranks": ranks, "sizes": sizes, "methods": methods, "methods_512": methods_big,
                     "views": args.views, "views_reduced": vmax or None, "elevation": args.elevation,
                     "ert": args.ert, "min_opacity": 0.0, "format": "raw", "repeats": args.repeats,
                     "png_reference": {"method": "1d-balanced", "repeats": 1} if not args.no_png else None,
                     "mpirun": "mpirun -np P --oversubscribe --mca pml ob1 --mca btl self,vader",
                     "keep": "of the repeats, the run with the lower median client round trip"},
        "volumes": {d: volume_info(args.data_dir, d) for d, _ in datasets},
        "pools": [],
    }
    t_all = time.perf_counter()
    for P in ranks:
        views = vmax["views"] if vmax and P >= vmax["min_p"] else args.views
        log(f"== P={P} ({'oversubscribed: ' + str(P) + ' ranks on ' + str(ncores) + ' cores' if P > ncores else 'not oversubscribed'}), {views} views, t={time.perf_counter() - t_all:.0f}s")
        pool = Pool(args.swpool, args.data_dir, P)
        entry = {"ranks": P, "oversubscribed": P > ncores, "views": views, "startup_s": pool.startup_s,
                 "rank_pids": pool.rank_pids, "memory": {"start": pool.memory()}, "loads": {}, "configs": [],
                 "png_reference": [], "loadavg": [loadavg()]}
        try:
            for ds, preset in datasets:
                rep, _, rt = pool.request({"type": "load", "dataset": ds})
                entry["loads"][ds] = {"load_ms": rep["load_ms"], "round_trip_ms": rt}
                entry["memory"]["after_load_" + ds] = pool.memory()
                # Warm-up: classification and the balanced cost projections are built once per TF.
                for m in ("1d-balanced", methods[0]):
                    pool.request(render_header(ds, preset, 0, args.elevation, 256, m, "raw", args.ert))
                for size in sizes:
                    ms = methods if size <= 256 else methods_big
                    runs = {m: [] for m in ms}
                    for k in range(args.repeats):  # repeats interleaved over methods: noise bursts hit both
                        for m in ms:
                            s = orbit(pool, ds, preset, size, m, "raw", views, args.elevation, args.ert)
                            s["loadavg"] = loadavg()
                            runs[m].append(s)
                            log(f"  P={P} {ds} {size} {m:12s} run {k}: fps_orbit {s['fps_orbit']:7.2f} "
                                f"median rt {s['median_round_trip_ms']:7.2f} ms, repart {s['repartitions']:2d} "
                                f"(t={time.perf_counter() - t_all:.0f}s, load {s['loadavg'][0]:.1f})")
                    for m in ms:
                        rr = runs[m]
                        best = min(range(len(rr)), key=lambda i: rr[i]["median_round_trip_ms"])
                        med = [r["median_round_trip_ms"] for r in rr]
                        fo = [r["fps_orbit"] for r in rr]
                        entry["configs"].append({
                            "dataset": ds, "preset": preset, "size": size, "method": m, "format": "raw",
                            "kept_run": best, "best": {k: v for k, v in rr[best].items()},
                            "runs_summary": [{k: v for k, v in r.items() if k != "frames"} for r in rr],
                            "other_runs_frames": [r["frames"] for i, r in enumerate(rr) if i != best],
                            "noise": {"median_round_trip_ms": med, "fps_orbit": fo,
                                      "median_spread_pct": 100 * (max(med) - min(med)) / min(med),
                                      "fps_orbit_spread_pct": 100 * (max(fo) - min(fo)) / min(fo)},
                        })
                    if not args.no_png:
                        s = orbit(pool, ds, preset, size, "1d-balanced", "png", views, args.elevation, args.ert)
                        s["loadavg"] = loadavg()
                        log(f"  P={P} {ds} {size} png 1d-balanced: fps_orbit {s['fps_orbit']:.2f} "
                            f"encode {s['median_ms']['encode']:.2f} ms")
                        entry["png_reference"].append({"dataset": ds, "size": size, "method": "1d-balanced",
                                                       "format": "png", "run": s})
                entry["memory"]["after_" + ds] = pool.memory()
                entry["loadavg"].append(loadavg())
            st, _, _ = pool.request({"type": "status"})
            entry["status"] = st
        finally:
            entry["shutdown_rc"] = pool.stop()
        res["pools"].append(entry)
    if not args.no_idle:
        run_idle(res, args)
    res["elapsed_s"] = time.perf_counter() - t_all
    res["machine"]["loadavg_end"] = loadavg()
    with open(jpath, "w") as f:
        json.dump(res, f, indent=1)
    log(f"wrote {jpath} ({res['elapsed_s']:.0f} s)")
    if not args.json_only:
        write_report(res, args.out)


# ---------------------------------------------------------------- report
def fmt(x, nd=2):
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def mib(b):
    return f"{b / 2**20:.1f}"


def write_report(res, out):
    L = []
    cores = res["machine"]["cores"]
    st = res["settings"]
    L.append("# Rank pool benchmark (`scripts/bench_pool.py`)\n")
    L.append(f"Started {res['started']}, {res.get('elapsed_s', 0):.0f} s; `{res['swpool']}` (built {res.get('swpool_built')} "
             f"from {res.get('built_from') or 'the working tree at HEAD ' + str(res.get('git_head'))}); {cores} cores; "
             f"load average at start {res['machine']['loadavg_start']}, at end {res['machine'].get('loadavg_end')}.")
    over = [p["ranks"] for p in res["pools"] if p["oversubscribed"]]
    L.append(f"`{st['mpirun']}`. **P = {', '.join(map(str, over))} are oversubscribed** (more ranks than the "
             f"{cores} cores), and the machine is shared: other engineers' builds ran during the measurement "
             "(load average above), so absolute figures are noisy; each orbit ran "
             f"{st['repeats']} times (interleaved over methods) and the run with the lower median round trip is kept.")
    views = sorted({p["views"] for p in res["pools"]})
    red = st.get("views_reduced")
    L.append(f"Orbit: azimuth 360 i / N (N = {st['views']}: 0, {360 / st['views']:g}, ..., {360 - 360 / st['views']:g}), elevation {st['elevation']}, zoom 1; "
             f"ert {st['ert']}, min_opacity 0, transparent background, format raw (png: one 1d-balanced reference orbit)."
             + (f" **Reduced to {red['views']} views (step {360 / red['views']:g} degrees) for P >= {red['min_p']}** "
                "to keep the run short; coarser steps repartition more often, so those repartition counts are not "
                "comparable one to one." if red else "")
             + ("" if st["methods_512"] == st["methods"] else
                f" **512x512 only for: {', '.join(st['methods_512'])}.**"))
    L.append("fps_orbit = frames / sum of client round trips (repartition frames included, what an orbiting user "
             "sees); fps_med = 1000 / median round trip (a typical frame). Stage figures are medians over the orbit "
             "of the reply's timings_ms (max over ranks; encode is rank 0's); rt = client round trip; "
             "\"no-rep\" = median round trip over the frames that did not repartition.\n")

    for ds in res["volumes"]:
        for size in st["sizes"]:
            rows = [(p, c) for p in res["pools"] for c in p["configs"] if c["dataset"] == ds and c["size"] == size]
            if not rows:
                continue
            meths = [m for m in st["methods"] if any(c["method"] == m for _, c in rows)]
            L.append(f"## {ds} ({rows[0][1]['preset']}), {size}x{size}: frames per second\n")
            L.append("| method | " + " | ".join(f"P={p['ranks']}{'*' if p['oversubscribed'] else ''} orbit / med"
                                                for p in res["pools"]) + " |")
            L.append("|---|" + "---|" * len(res["pools"]))
            for m in meths:
                cells = []
                for p in res["pools"]:
                    c = next((c for c in p["configs"] if c["dataset"] == ds and c["size"] == size and c["method"] == m), None)
                    cells.append(f"{c['best']['fps_orbit']:.1f} / {c['best']['fps_median']:.1f}" if c else "-")
                L.append(f"| {m} | " + " | ".join(cells) + " |")
            L.append("\n\\* oversubscribed.\n")
            L.append(f"### {ds} {size}x{size}: stage medians (ms), repartitions, noise\n")
            L.append("| P | method | repart | render | warp | composite | encode | total | rt | no-rep rt | "
                     "imbalance | repartitioned / views | repart ms med (max) | MiB moved med (sum) | "
                     "case | run-to-run spread med rt / fps |")
            L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
            for p, c in rows:
                b = c["best"]
                md = b["median_ms"]
                nr = (b["median_ms_no_repartition"] or {}).get("round_trip")
                rb = b["repartition_bytes"]
                rm = b["repartition_ms"]
                L.append(
                    f"| {p['ranks']}{'*' if p['oversubscribed'] else ''} | {c['method']} | {fmt(md['repartition'])} | "
                    f"{fmt(md['render'])} | {fmt(md['warp'])} | {fmt(md['composite'])} | {fmt(md['encode'])} | "
                    f"{fmt(md['total'])} | {fmt(b['median_round_trip_ms'])} | {fmt(nr)} | "
                    f"{fmt(b['render_imbalance_median'])} | {b['repartitions']} / {b['views']} | "
                    + (f"{fmt(rm['median'], 1)} ({fmt(rm['max'], 1)})" if b['repartitions'] else "-") + " | "
                    + (f"{mib(rb['median'])} ({mib(rb['sum'])})" if b['repartitions'] else "-") + " | "
                    f"{','.join(b['cases'])} | {c['noise']['median_spread_pct']:.0f}% / {c['noise']['fps_orbit_spread_pct']:.0f}% |")
            L.append("")
    if any(p["png_reference"] for p in res["pools"]):
        L.append("## PNG reference (1d-balanced, one run)\n")
        L.append("| data set | size | P | fps_orbit | fps_med | encode med ms | total med ms | rt med ms | raw rt med ms (same method) |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for p in res["pools"]:
            for r in p["png_reference"]:
                s = r["run"]
                raw = next((c for c in p["configs"] if c["dataset"] == r["dataset"] and c["size"] == r["size"]
                            and c["method"] == r["method"]), None)
                L.append(f"| {r['dataset']} | {r['size']} | {p['ranks']}{'*' if p['oversubscribed'] else ''} | "
                         f"{s['fps_orbit']:.1f} | {s['fps_median']:.1f} | {fmt(s['median_ms']['encode'])} | "
                         f"{fmt(s['median_ms']['total'])} | {fmt(s['median_round_trip_ms'])} | "
                         f"{fmt(raw['best']['median_round_trip_ms']) if raw else '-'} |")
        L.append("")

    if res.get("previous_run"):
        pr = res["previous_run"]
        L.append(f"## Earlier run, for scale of the noise ({pr['note']})\n")
        L.append("fps_orbit earlier -> this run, 256x256 (same settings; the earlier binary is older code, so the "
                 "difference mixes code changes with machine noise).\n")
        for ds in res["volumes"]:
            L.append(f"| {ds} 256 | " + " | ".join(f"P={p['ranks']}" for p in res["pools"]) + " |")
            L.append("|---|" + "---|" * len(res["pools"]))
            for m in st["methods"]:
                cells = []
                for p in res["pools"]:
                    c = next((c for c in p["configs"] if c["dataset"] == ds and c["size"] == 256 and c["method"] == m), None)
                    o = pr["fps_orbit"].get(f"{p['ranks']}/{ds}/256/{m}")
                    cells.append(f"{fmt(o, 1)} -> {c['best']['fps_orbit']:.1f}" if c else "-")
                L.append(f"| {m} | " + " | ".join(cells) + " |")
            L.append("")
        L.append(f"Earlier idle test: CPU {fmt(pr.get('idle_cpu_percent'), 2)}% of one core at --idle-sleep-us 500.\n")
    L.append("## Memory per rank\n")
    L.append("Each rank keeps its home z-slab as 16-bit class + 16-bit normal code per voxel (4 B/voxel / P) "
             "and its current module store as packed 32-bit class+normal (4 B/voxel of the module, plus the "
             "store margin), plus the module's run-length encoding; a load reads only the rank's slab and a "
             "1-slice halo, as float32, transiently. So the data a rank holds is about 2 x float32 size / P plus "
             "encodings, on top of the process' fixed cost (MPI, zmq, code), which \"start\" shows.\n")
    L.append("| data set | dims | stored (" + "/".join(sorted({v['dtype'] for v in res['volumes'].values()})) +
             ") MiB | float32 MiB | classes+normals MiB |")
    L.append("|---|---|---|---|---|")
    for ds, v in res["volumes"].items():
        L.append(f"| {ds} | {'x'.join(map(str, v['dims']))} | {mib(v['stored_bytes'])} ({v['dtype']}) | "
                 f"{mib(v['float32_bytes'])} | {mib(v['classes_normals_bytes'])} |")
    L.append("")
    L.append("VmHWM (peak) and VmRSS per rank, MiB; \"+data\" = VmHWM minus the rank's VmRSS right after start; "
             "\"anon +\" = growth of RssAnon (private heap) since start. About 86 MiB of every rank's RSS is RssFile "
             "(shared libraries, shared between ranks in the page cache). "
             "Stages: start (empty pool), after the first data set's orbits (only it resident), after the second "
             "(both resident).\n")
    dss = list(res["volumes"])
    L.append("| P | stage | float32/P MiB | stored/P MiB | rank: VmHWM / VmRSS (+data) MiB | max +data / (float32/P) |")
    L.append("|---|---|---|---|---|---|")
    for p in res["pools"]:
        P = p["ranks"]
        start = {m["rank"]: m for m in p["memory"]["start"]}
        stages = [("start", "start", [])] + [("after_" + d, f"after {d}", dss[:i + 1]) for i, d in enumerate(dss)]
        for key, label, resident in stages:
            mm = p["memory"].get(key)
            if not mm:
                continue
            f32 = sum(res["volumes"][d]["float32_bytes"] for d in resident)
            sto = sum(res["volumes"][d]["stored_bytes"] for d in resident)
            cells = []
            plus = []
            for m in mm:
                add = m["VmHWM"] - start[m["rank"]]["VmRSS"]
                plus.append(add)
                anon = m.get("RssAnon", 0) - start[m["rank"]].get("RssAnon", 0)
                cells.append(f"{m['rank']}: {mib(m['VmHWM'])} / {mib(m['VmRSS'])}"
                             + (f" (+{mib(add)}, anon +{mib(anon)})" if resident else f" (anon {mib(m.get('RssAnon', 0))})"))
            ratio = f"{max(plus) / (f32 / P):.2f}" if resident else "-"
            L.append(f"| {P}{'*' if p['oversubscribed'] else ''} | {label} | {mib(f32 / P) if resident else '-'} | "
                     f"{mib(sto / P) if resident else '-'} | {'; '.join(cells)} | {ratio} |")
    L.append("")
    L.append("`status` (resident data-structure bytes summed over ranks, after both data sets):\n")
    L.append("| P | " + " | ".join(dss) + " |")
    L.append("|---|" + "---|" * len(dss))
    for p in res["pools"]:
        by = {d["name"]: d["bytes"] for d in p.get("status", {}).get("datasets", [])}
        L.append(f"| {p['ranks']} | " + " | ".join(f"{mib(by[d])} MiB total, {mib(by[d] / p['ranks'])} MiB/rank"
                                                if d in by else "-" for d in dss) + " |")
    L.append("")
    if "idle" in res:
        I = res["idle"]
        L.append(f"## Idle cost (P = {I['ranks']}{', oversubscribed' if I['oversubscribed'] else ''}, "
                 f"{I['dataset']} loaded, {len(I['rounds'])} rounds per setting)\n")
        L.append("CPU = utime+stime of all swpool ranks over the idle period (/proc/PID/stat), as % of one core; "
                 "first = client round trip of the first render after the idle period; next-10 = median of the "
                 "following 10 identical renders (256x256 1d-balanced, same view, so no repartition). "
                 "status = the same with a `status` request (broadcast + allreduce, almost no work) after "
                 "5 s idle, where the wake-up cost is not buried under the render's noise. Targets: CPU < "
                 f"{I['targets']['cpu_percent_total']}% total, first - median <= {I['targets']['first_request_delta_ms']} ms.\n")
        L.append("| --idle-sleep-us | round | CPU % (all ranks) | per rank % | mpirun % | first ms | next-10 median ms | "
                 "first - median ms | status first / median ms | load avg |")
        L.append("|---|---|---|---|---|---|---|---|---|---|")
        for V in [I] + res.get("idle_variants", []):
            for k, r in enumerate(V["rounds"]):
                sp = r.get("status_probe")
                L.append(f"| {V.get('idle_sleep_us', 500)} | {k} | {r['cpu_percent_of_one_core_total']:.2f} | "
                         f"{', '.join(f'{x:.2f}' for x in r['cpu_percent_per_rank'])} | {r['mpirun_cpu_percent']:.2f} | "
                         f"{r['first_round_trip_ms']:.2f} | {r['next10_median_ms']:.2f} | {r['first_minus_median_ms']:+.2f} | "
                         + (f"{sp['first_ms']:.2f} / {sp['next10_median_ms']:.2f}" if sp else "-")
                         + f" | {r['loadavg_before'][0]:.1f} |")
        L.append("")
        for V in [I] + res.get("idle_variants", []):
            L.append(f"- `--idle-sleep-us {V.get('idle_sleep_us', 500)}`: median over rounds CPU "
                     f"{V['cpu_percent_median']:.2f}% of one core (max {V['cpu_percent_max']:.2f}%), render first - median "
                     f"{V['first_minus_median_ms_median']:+.2f} ms (max {V['first_minus_median_ms_max']:+.2f} ms)"
                     + (f", status first - median {V['status_first_minus_median_ms_median']:+.2f} ms"
                        if V.get("status_first_minus_median_ms_median") is not None else "") + ".")
        L.append("")
    with open(os.path.join(out, "pool.md"), "w") as f:
        f.write("\n".join(L) + "\n")
    plot(res, os.path.join(out, "pool_scaling.png"))


def plot(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    st = res["settings"]
    panels = [(ds, s) for ds in res["volumes"] for s in st["sizes"]]
    fig, axes = plt.subplots(2, len(panels), figsize=(4.2 * len(panels), 7.5), squeeze=False, sharex=True)
    colors = dict(zip(PARTITION_METHODS, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for j, (ds, size) in enumerate(panels):
        for row, key, title in ((0, "fps_orbit", "orbit fps (repartitions included)"),
                                (1, "fps_median", "fps of the median frame")):
            ax = axes[row][j]
            for m in st["methods"]:
                pts = [(p["ranks"], c["best"][key]) for p in res["pools"] for c in p["configs"]
                       if c["dataset"] == ds and c["size"] == size and c["method"] == m]
                if pts:
                    ax.plot(*zip(*pts), marker="o", label=m, color=colors.get(m))
            ax.set_xscale("log", base=2)
            ranks = [p["ranks"] for p in res["pools"]]
            ax.set_xticks(ranks)
            ax.set_xticklabels([f"{r}{'*' if r > res['machine']['cores'] else ''}" for r in ranks])
            ax.axvspan(res["machine"]["cores"] * 1.41, max(ranks) * 1.2, color="0.92", zorder=0)
            ax.set_title(f"{ds} {size}x{size}: {title}", fontsize=9)
            ax.grid(True, alpha=0.3)
            if j == 0:
                ax.set_ylabel("frames / s")
            if row == 1:
                ax.set_xlabel("ranks P (* / grey: oversubscribed)")
    axes[0][0].legend(fontsize=7)
    red = st.get("views_reduced")
    la = [r["loadavg"][0] for p in res["pools"] for c in p["configs"] for r in c["runs_summary"] if r.get("loadavg")] or [0]
    fig.suptitle(f"swpool, {st['views']}-view orbit" + (f" ({red['views']} views for P >= {red['min_p']})" if red else "")
                 + f", raw; {res['machine']['cores']}-core machine shared with other builds (load average "
                 f"{min(la):.0f}-{max(la):.0f})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
