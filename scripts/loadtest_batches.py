#!/usr/bin/env python3
"""loadtest_batches.py: frame-parallel batches on and off, side by side, with scripts/loadtest.py.

Starts two services at P = 2 on free ports (swpool --frame-batches true and false: settings.frame_batches),
warms both (loadtest.warm_service), then runs the same load-test cases against both, interleaved, for
several rounds: 1 and 8 REST clients orbiting and 64 REST clients retrying 429/503 at once (cthead 256x256 png, 10 s each). Writes
results/loadtest/batches.{md,json}: per round and case the total frames/s, and the medians over rounds of
issue 9's ratios (8 clients against 1; 64 retrying against 8). One round's figures move a lot on a shared
machine; the medians of same-round ratios are what to quote.
Usage: .venv/bin/python scripts/loadtest_batches.py [--rounds 3] [--seconds 10] [--out results/loadtest]
"""
from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import loadtest  # noqa: E402
from bench_parallel import Service, parse_args as bench_parallel_args  # noqa: E402  (its service launcher)

CASES = {"rest1": ["--rest", "1"], "rest8": ["--rest", "8"], "rest64-ignore": ["--rest", "64", "--retry-after", "ignore"]}


def steal_range(rounds: list[dict]) -> str:
    """The hypervisor's steal over the runs (loadtest's cpu.steal_cores), when they measured it."""
    xs = [g[k].get("steal_cores") for g in rounds for k in g]
    xs = [x for x in xs if x is not None]
    return f"; the hypervisor's steal {min(xs):.2f}-{max(xs):.2f} of the 2 cores" if xs else ""


def one(url: str, case: str, seconds: float) -> dict:
    args = loadtest.parse_args(["--url", url, "--ws", "0", "--seconds", str(seconds), "--dataset", "cthead",
                                "--size", "256x256", "--format", "png", *CASES[case]])
    res = loadtest.run(loadtest.run_load(args), args.loop)
    per = (res.get("cpu") or {}).get("ms_per_frame") or {}
    batches = res["rest"]["batches"]
    return {"fps": res["total"]["fps"], "p50_ms": res["total"]["latency_ms"]["p50"],
            "p95_ms": res["total"]["latency_ms"]["p95"], "errors": res["errors"]["total"],
            "cpu_ms_per_frame": {"loadtest": per.get("loadtest"), "server": per.get("server"),
                                 "ranks": per.get("by_rank")},
            "batched_fraction": batches["batched_fraction"], "loadavg_before": res["machine"]["loadavg_before"][0],
            "steal_cores": res["cpu"].get("steal_cores")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=ROOT / "results/loadtest")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="sw-loadtest-batches-"))
    launch = bench_parallel_args([])  # the benchmarks' defaults: build/bin/swpool, the data folders
    services = {}
    rounds = []
    try:
        for mode in ("on", "off"):
            services[mode] = Service(2, launch, work, name=f"batches-{mode}",
                                     env_extra={"SHEARWATER_FRAME_BATCHES": "true" if mode == "on" else "false"})
            services[mode].wait_up(time.monotonic() + 60)
        for n, mode in enumerate(("on", "off")):  # as loadtest_ab.py: both calibrate in the one pause
            loadtest.warm_service(f"http://127.0.0.1:{services[mode].port}", pause_s=loadtest.WARM_PAUSE_S if n else 0.0)
        for n in range(a.rounds):
            got = {}
            for case in CASES:
                for mode in (("on", "off") if n % 2 == 0 else ("off", "on")):  # the order alternates
                    got[f"{case}/{mode}"] = one(f"http://127.0.0.1:{services[mode].port}", case, a.seconds)
                    print(f"round {n} {case:14s} batches {mode:3s} {got[f'{case}/{mode}']['fps']:7.1f} frames/s",
                          flush=True)
            rounds.append(got)
    finally:
        for s in services.values():
            s.stop()
        shutil.rmtree(work, ignore_errors=True)
    ratio = {}
    for mode in ("on", "off"):
        r81 = [g[f"rest8/{mode}"]["fps"] / g[f"rest1/{mode}"]["fps"] for g in rounds]
        r648 = [g[f"rest64-ignore/{mode}"]["fps"] / g[f"rest8/{mode}"]["fps"] for g in rounds]
        ratio[mode] = {"rest8_over_rest1": r81, "rest64_over_rest8": r648,
                       "median_rest8_over_rest1": statistics.median(r81),
                       "median_rest64_over_rest8": statistics.median(r648)}
    gain = [g["rest8/on"]["fps"] / g["rest8/off"]["fps"] for g in rounds]
    out = {"tool": "scripts/loadtest_batches.py", "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "git_commit": loadtest.git_commit(), "swpool": str(launch.swpool), "args": vars(a) | {"out": str(a.out)}, "rounds": rounds,
           "ratios": ratio, "rest8_on_over_off": gain, "median_rest8_on_over_off": statistics.median(gain)}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "batches.json").write_text(json.dumps(out, indent=1))
    lines = ["# Frame-parallel batches on and off (issue 9)", "",
             f"`.venv/bin/python scripts/loadtest_batches.py --rounds {a.rounds} --seconds {a.seconds:g}` at commit "
             f"{out['git_commit']}: two services at P = 2 ({launch.swpool} --frame-batches true / false), cthead 256x256 png, "
             "the cases interleaved, the order alternating between rounds. Total frames/s per round:", "",
             "| round | case | batches on | batches off | on / off |", "|---|---|---|---|---|"]
    for n, g in enumerate(rounds):
        for case in CASES:
            on, off = g[f"{case}/on"], g[f"{case}/off"]
            lines.append(f"| {n} | {case} | {on['fps']:.1f} | {off['fps']:.1f} | {on['fps'] / off['fps']:.2f} |")
    lines += ["", "Medians over rounds of the same-round ratios (issue 9's targets: 8 clients at least 1.5x one; "
              "64 clients retrying at once at least 0.8x the 8-client figure):", ""]
    for mode in ("on", "off"):
        r = ratio[mode]
        lines.append(f"- batches {mode}: 8 against 1 {r['median_rest8_over_rest1']:.2f}x "
                     f"(rounds {', '.join(f'{x:.2f}' for x in r['rest8_over_rest1'])}); 64 retrying against 8 "
                     f"{r['median_rest64_over_rest8']:.2f}x (rounds {', '.join(f'{x:.2f}' for x in r['rest64_over_rest8'])})")
    lines.append(f"- 8 clients, batches on against off: {out['median_rest8_on_over_off']:.2f}x "
                 f"(rounds {', '.join(f'{x:.2f}' for x in gain)})")
    loads = [g[k]["loadavg_before"] for g in rounds for k in g]
    lines += ["", f"CPU per frame served, medians over rounds (ms; the load test, the server, each rank), the frames "
              f"that came from frame-parallel batches, and the host's 1-minute load average before the runs "
              f"({min(loads):.1f}-{max(loads):.1f}; 2 cores){steal_range(rounds)}:", "",
              "| case | batches | load test | server | rank 0 | rank 1 | from batches |", "|---|---|---|---|---|---|---|"]

    def med(xs: list) -> str:
        xs = [x for x in xs if x is not None]
        return f"{statistics.median(xs):.2f}" if xs else "-"
    for case in CASES:
        for mode in ("on", "off"):
            runs = [g[f"{case}/{mode}"] for g in rounds]
            cpu = [r["cpu_ms_per_frame"] for r in runs]
            ranks = [c["ranks"] or [] for c in cpu]
            lines.append(f"| {case} | {mode} | {med([c['loadtest'] for c in cpu])} | {med([c['server'] for c in cpu])} | "
                         f"{med([r[0] if len(r) > 0 else None for r in ranks])} | "
                         f"{med([r[1] if len(r) > 1 else None for r in ranks])} | "
                         f"{100 * statistics.median(r['batched_fraction'] or 0 for r in runs):.0f}% |")
    (a.out / "batches.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-(7 + 2 * len(CASES)):]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
