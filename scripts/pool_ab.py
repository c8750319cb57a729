#!/usr/bin/env python3
"""pool_ab.py: two swpool builds as two pools of P ranks side by side, every frame sent to both in turn.

On this shared 2-core host the speed moves by up to 2x within minutes, so a benchmark run of build A and then
one of build B compares the host's hours, not the builds (bench_pool.py and bench_parallel.py A/B runs showed
differences of up to 40% either way that this does not). Here each view goes to A and then to B (the order
alternating frame by frame), through the pool's own socket (bench_pool.Pool: no server), and the medians of
the pool's own total (timings_ms.total), its composite stage and the client round trip are compared per case.
Only one pool works at a time; the other's ranks sleep on their futex. Take the benchmark lock around it.
Usage: .venv/bin/python scripts/pool_ab.py --a-swpool BIN --b-swpool BIN [--ranks 2] [--rounds 3]
       [--views 36] [--size 256] [--cases engine:slice,mrbrain:1d-balanced,...] [--residency distributed]
       [--orbit twoaxis] [--a-residency replicated --b-residency distributed] [--json OUT.json]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import bench_pool  # noqa: E402  (its Pool launcher and render header)

from bench_parallel import PRESETS, orbit_views as bench_orbits  # noqa: E402  (TF presets; the two-axis orbit)
DEFAULT_CASES = ("engine:slice,mrbrain:slice,mrbrain:sheared,mrbrain:1d-balanced,engine:1d-balanced,"
                 "cthead:1d-balanced")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a-swpool", required=True, help="build A's swpool (the binary must be named swpool)")
    ap.add_argument("--b-swpool", required=True, help="build B's swpool")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3, help="passes over each case's orbit")
    ap.add_argument("--views", type=int, default=36, help="views of the orbit (the first of the first pass is not timed)")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--elevation", type=float, default=20)
    ap.add_argument("--orbit", default="azimuth", choices=["azimuth", "twoaxis"],
                    help="azimuth: --views views about the vertical axis at --elevation; twoaxis: bench_parallel's "
                         "orbit about two axes at once (60 views, 3 degrees azimuth and 2 elevation a frame)")
    ap.add_argument("--ert", type=float, default=0.95)
    ap.add_argument("--cases", default=DEFAULT_CASES, help="comma list of DATASET:METHOD")
    ap.add_argument("--data-dir", default="/work/shared/data")
    ap.add_argument("--residency", default=None, choices=["auto", "replicated", "distributed"],
                    help="swpool --residency of both pools (default: swpool's)")
    ap.add_argument("--a-residency", default=None, choices=["auto", "replicated", "distributed"],
                    help="build A's residency instead of --residency (one binary as A and B: the residencies side by side)")
    ap.add_argument("--b-residency", default=None, choices=["auto", "replicated", "distributed"],
                    help="build B's residency instead of --residency")
    ap.add_argument("--memory-limit-mb", type=float, default=None, help="swpool --memory-limit-mb of both pools")
    ap.add_argument("--json", type=Path, default=None)
    return ap.parse_args(argv)


def run_case(pools: dict, dataset: str, method: str, args: argparse.Namespace) -> dict:
    """Medians per build over every timed frame of one case, and B / A."""
    seen = {k: {"total": [], "composite": [], "round_trip": []} for k in pools}
    moved = {k: 0 for k in pools}  # bytes the timed frames moved between ranks (distributed residency)
    passes = {k: [] for k in pools}  # per pass: the sum of the pool's totals (the first pass fills the stores)
    views = orbit_views(args)
    for rnd in range(args.rounds):
        for k in pools:
            passes[k].append(0.0)
        for i, (azimuth, elevation) in enumerate(views):
            header = bench_pool.render_header(dataset, PRESETS[dataset], azimuth, elevation, args.size, method, "raw",
                                              args.ert)
            order = list(pools) if (i + rnd) % 2 == 0 else list(pools)[::-1]
            for k in order:
                reply, _, rt = pools[k].request(header)
                passes[k][-1] += reply["timings_ms"]["total"]
                if rnd == 0 and i == 0:
                    continue  # the case's first frame plans and encodes
                seen[k]["total"].append(reply["timings_ms"]["total"])
                seen[k]["composite"].append(reply["timings_ms"].get("composite", 0.0))
                seen[k]["round_trip"].append(rt)
                moved[k] += reply.get("bytes_moved", 0)
    med = {k: {m: statistics.median(v) for m, v in s.items()} for k, s in seen.items()}
    # The orbit's whole time (its repartitions included) beside the medians, which a few slow frames leave alone.
    total = {k: {"total": sum(s["total"]), "round_trip": sum(s["round_trip"])} for k, s in seen.items()}
    # And its slowest frames: what a change that spreads a frame's work over others (or gathers it) moves.
    worst = {k: {"max": max(s["total"]), "p95": sorted(s["total"])[int(0.95 * (len(s["total"]) - 1))]}
             for k, s in seen.items()}
    return {"dataset": dataset, "method": method, "frames": len(seen["a"]["total"]), "median_ms": med,
            "b_over_a": {m: med["b"][m] / med["a"][m] if med["a"][m] else None for m in med["a"]},
            "sum_ms": total, "sum_b_over_a": {m: total["b"][m] / total["a"][m] for m in total["a"]},
            "worst_total_ms": worst, "pass_sum_ms": passes,
            "pass_b_over_a": [b / a if a else None for a, b in zip(passes["a"], passes["b"])],
            "bytes_moved": moved}


def orbit_views(args: argparse.Namespace) -> list[tuple[float, float]]:
    """(azimuth, elevation) of each view of the orbit, in order."""
    if args.orbit == "twoaxis":
        return bench_orbits(quick=False)["twoaxis"]
    return [(360.0 * i / args.views, args.elevation) for i in range(args.views)]


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    cases = [c.split(":", 1) for c in args.cases.split(",") if c]
    residency = {k: getattr(args, f"{k}_residency") or args.residency for k in ("a", "b")}
    limit = ["--memory-limit-mb", str(args.memory_limit_mb)] if args.memory_limit_mb else []
    extra = {k: (["--residency", r] if r else []) + limit for k, r in residency.items()}
    # Each pool its own endpoint: a second bind of one ipc path takes the path from the first pool.
    pools = {"a": bench_pool.Pool(args.a_swpool, args.data_dir, args.ranks, extra_args=extra["a"], tag="-a"),
             "b": bench_pool.Pool(args.b_swpool, args.data_dir, args.ranks, extra_args=extra["b"], tag="-b")}
    out = {"ranks": args.ranks, "size": args.size, "rounds": args.rounds, "views": args.views, "orbit": args.orbit,
           "elevation": args.elevation, "residency": args.residency, "a_residency": residency["a"],
           "b_residency": residency["b"], "memory_limit_mb": args.memory_limit_mb,
           "a": args.a_swpool, "b": args.b_swpool, "cases": []}
    try:
        for pool in pools.values():
            for dataset in sorted({d for d, _ in cases}):
                pool.request({"type": "load", "dataset": dataset})
        for dataset, method in cases:
            ticks = bench_pool.host_ticks()
            res = run_case(pools, dataset, method, args)
            res["steal_share"] = bench_pool.steal_share(ticks, bench_pool.host_ticks())  # both builds alike (interleaved)
            out["cases"].append(res)
            a, b, r = res["median_ms"]["a"], res["median_ms"]["b"], res["b_over_a"]
            print(f"P={args.ranks} {dataset:8s} {method:12s} total A {a['total']:.2f} B {b['total']:.2f} ms "
                  f"(B/A {r['total']:.3f}); composite A {a['composite']:.2f} B {b['composite']:.2f}; "
                  f"round trip A {a['round_trip']:.2f} B {b['round_trip']:.2f} ms; orbit sum B/A "
                  f"{res['sum_b_over_a']['total']:.3f}; p95 A {res['worst_total_ms']['a']['p95']:.1f} "
                  f"B {res['worst_total_ms']['b']['p95']:.1f}, max A {res['worst_total_ms']['a']['max']:.1f} "
                  f"B {res['worst_total_ms']['b']['max']:.1f} ms; MiB moved A {res['bytes_moved']['a'] / 2**20:.0f} "
                  f"B {res['bytes_moved']['b'] / 2**20:.0f}; passes B/A "
                  + " ".join(f"{x:.3f}" for x in res["pass_b_over_a"] if x is not None)
                  + f"; the hypervisor's steal {100 * (res['steal_share'] or 0):.0f}%",
                  flush=True)
    finally:
        for pool in pools.values():
            pool.stop()
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
