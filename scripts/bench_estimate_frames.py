#!/usr/bin/env python3
"""What the background calibration costs the frames (docs/estimate.md): two real pools (mpirun, 2 ranks each), one
with `--estimate true` and one with `--estimate false`, render the same orbits in interleaved rounds. Each round
starts with a data set and transfer function neither pool has seen, so the estimating pool calibrates while the
round's frames run. Frame times: the pool's timings_ms.total and the client's round trip. Writes
results/estimate_frames.json; prints medians, 95th percentiles and ratios.

    flock /work/helpers/bench.lock .venv/bin/python scripts/bench_estimate_frames.py --swpool build/bin/swpool
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import time
from pathlib import Path

import zmq

REPO = Path(__file__).resolve().parent.parent
ROUNDS = [("cthead", "ct-bone"), ("mrbrain", "mr-brain"), ("engine", "engine"), ("cthead", "ct-skin"),
          ("mrbrain", "linear-grey"), ("engine", "linear-grey")]


class Pool:
    def __init__(self, swpool: str, data: str, estimate: bool, tag: str):
        self.endpoint = f"ipc:///tmp/sw-estimate-frames-{os.getpid()}-{tag}.sock"
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
        self.proc = subprocess.Popen(
            ["mpirun", "-np", "2", "--mca", "pml", "ob1", "--mca", "btl", "self,vader", swpool, "--endpoint",
             self.endpoint, "--data-dir", data, "--estimate", "true" if estimate else "false"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self.sock = zmq.Context.instance().socket(zmq.DEALER)
        self.sock.connect(self.endpoint)
        self.n = 0
        while True:  # until it answers a ping
            try:
                self.ask({"type": "ping"}, timeout_ms=500)
                break
            except TimeoutError:
                if self.proc.poll() is not None:
                    raise RuntimeError("swpool exited")

    def ask(self, header: dict, timeout_ms: int = 30000) -> dict:
        self.n += 1
        self.sock.send_multipart([b"", json.dumps({"v": 1, "id": self.n, **header}).encode()])
        while True:
            if not self.sock.poll(timeout_ms):
                raise TimeoutError(header)
            frames = self.sock.recv_multipart()
            reply = json.loads(frames[1])
            if reply.get("id") == self.n:
                return reply

    def close(self) -> None:
        try:
            self.ask({"type": "shutdown"}, timeout_ms=5000)
        except TimeoutError:
            pass
        self.proc.wait(timeout=20)


def orbit(pool: Pool, dataset: str, tf: str, frames: int, size: int) -> dict:
    pool.ask({"type": "load", "dataset": dataset}, timeout_ms=120000)
    total, trip, ready_at = [], [], None
    for k in range(frames):
        t0 = time.perf_counter()
        h = pool.ask({"type": "render", "dataset": dataset, "view": {"azimuth": 2 * k, "elevation": 20},
                      "width": size, "height": size, "transfer_function": tf, "method": "1d", "format": "raw"})
        trip.append((time.perf_counter() - t0) * 1e3)
        assert h["ok"], h
        total.append(h["timings_ms"]["total"])
        if ready_at is None and h.get("estimate") == "ready":
            ready_at = k
    return {"total_ms": total, "round_trip_ms": trip, "ready_at_frame": ready_at}


def summary(values: list[float]) -> dict:
    s = sorted(values)
    return {"median": statistics.median(s), "p95": s[int(0.95 * (len(s) - 1))], "max": s[-1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--swpool", default=str(REPO / "build" / "bin" / "swpool"))
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--json", type=Path, default=REPO / "results" / "estimate_frames.json")
    args = ap.parse_args()
    pools = {"on": Pool(args.swpool, args.data, True, "on"), "off": Pool(args.swpool, args.data, False, "off")}
    runs = {"on": [], "off": []}
    try:
        for n, (dataset, tf) in enumerate(ROUNDS):
            order = ("on", "off") if n % 2 == 0 else ("off", "on")
            for name in order:
                r = orbit(pools[name], dataset, tf, args.frames, args.size)
                r.update(dataset=dataset, transfer_function=tf)
                runs[name].append(r)
                print(f"round {n} {dataset}/{tf} estimate {name}: median {statistics.median(r['total_ms']):.2f} ms "
                      f"pool, {statistics.median(r['round_trip_ms']):.2f} ms round trip; ready at frame "
                      f"{r['ready_at_frame']}", flush=True)
                if name == "on":  # the calibration finishes before the other pool's round
                    while pools["on"].ask({"type": "render", "dataset": dataset, "width": 16, "height": 16,
                                           "transfer_function": tf, "format": "raw"}).get("estimate") != "ready":
                        time.sleep(0.2)
    finally:
        for p in pools.values():
            p.close()
    out = {"frames_per_round": args.frames, "size": args.size, "ranks": 2, "rounds": [list(r) for r in ROUNDS],
           "runs": runs, "summary": {}}
    for name in runs:
        out["summary"][name] = {k: summary([v for r in runs[name] for v in r[k]]) for k in ("total_ms", "round_trip_ms")}
        out["summary"][name]["ready_at_frame"] = [r["ready_at_frame"] for r in runs[name]]
    for k in ("total_ms", "round_trip_ms"):
        on, off = out["summary"]["on"][k], out["summary"]["off"][k]
        print(f"{k}: estimate on median {on['median']:.2f} p95 {on['p95']:.2f}; off median {off['median']:.2f} "
              f"p95 {off['p95']:.2f}; ratio on/off median {on['median'] / off['median']:.3f} p95 {on['p95'] / off['p95']:.3f}")
    # The frames while a calibration was running (before `ready`) against the same frames of the other pool.
    during_on, during_off = [], []
    for a, b in zip(runs["on"], runs["off"]):
        k = a["ready_at_frame"] or len(a["total_ms"])
        during_on += a["total_ms"][:k]
        during_off += b["total_ms"][:k]
    out["during_calibration"] = {"on": summary(during_on), "off": summary(during_off), "frames": len(during_on)}
    print(f"frames while calibrating ({len(during_on)}): on median {out['during_calibration']['on']['median']:.2f} "
          f"p95 {out['during_calibration']['on']['p95']:.2f}; off median {out['during_calibration']['off']['median']:.2f} "
          f"p95 {out['during_calibration']['off']['p95']:.2f}")
    args.json.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
