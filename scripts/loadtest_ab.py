#!/usr/bin/env python3
"""loadtest_ab.py: two builds of the service (server tree, swpool, settings) side by side, interleaved, with scripts/loadtest.py.

Starts service A and service B at P = 2 on free ports, warms each (a short orbit, then a pause so that an
error-estimate calibration, when on, is done before anything is measured), then runs the same load-test cases
against both for several rounds, the order alternating between rounds (cthead 256x256 png). Prints per round
and case total frames/s, p50/p95, the CPU per frame served (load test, server, each rank), and the medians over
rounds of issue 9's ratios: 8 clients against 1 (throughput) and the 8-client p95 against the one-client p50.
Only one service is measured at a time; the other idles (heartbeat pings). Take the benchmark lock around it.
Usage: .venv/bin/python scripts/loadtest_ab.py [--rounds 3] [--seconds 6] [--cases rest1,rest8]
       [--a-server-dir DIR] [--b-server-dir DIR] [--a-swpool BIN] [--b-swpool BIN]
       [--a-env K=V ...] [--b-env K=V ...] [--estimate] [--json OUT.json]
"""
from __future__ import annotations

import argparse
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

CASES = {"rest1": ["--rest", "1"], "rest2": ["--rest", "2"], "rest4": ["--rest", "4"], "rest8": ["--rest", "8"],
         "rest16": ["--rest", "16"], "ws1": ["--rest", "0", "--ws", "1"],  # one viewer dragging at 60 Hz
         "ws1-512": ["--rest", "0", "--ws", "1", "--size", "512x512"],
         "ws4": ["--rest", "0", "--ws", "4"], "ws16": ["--rest", "0", "--ws", "16"]}


def one(url: str, case: str, seconds: float) -> dict:
    """One load-test run: its totals, CPU split and latency figures."""
    args = loadtest.parse_args(["--url", url, "--ws", "0", "--seconds", str(seconds), "--dataset", "cthead",
                                "--size", "256x256", "--format", "png", *CASES[case]])
    res = loadtest.run(loadtest.run_load(args), args.loop)
    per = (res.get("cpu") or {}).get("ms_per_frame") or {}
    return {"fps": res["total"]["fps"], "p50_ms": res["total"]["latency_ms"]["p50"],
            "p95_ms": res["total"]["latency_ms"]["p95"], "p99_ms": res["total"]["latency_ms"]["p99"],
            "errors": res["errors"]["total"], "client_fps": [c["fps"] for c in res["clients"]],
            "cpu_ms_per_frame": {"loadtest": per.get("loadtest"), "server": per.get("server"),
                                 "ranks": per.get("by_rank")},
            "cores_busy": (res.get("cpu") or {}).get("cores_busy"),
            "others_cores": (res.get("cpu") or {}).get("others_cores"),
            "stages_ms": (res["rest"] or res["ws"]).get("stages_ms"),
            "loadavg_before": res["machine"]["loadavg_before"][0]}


def f2(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def own_ms(r: dict) -> float | None:
    """The server's own time of a run: the median frame's server minus pool round trip (loadtest's "overhead")."""
    return (r.get("stages_ms") or {}).get("overhead")


def spread(xs: list[float | None]) -> str:
    """`median ms (worst round W; rounds a, b, ...)` of the rounds that have the figure."""
    got = [x for x in xs if x is not None]
    if not got:
        return "-"
    return f"{statistics.median(got):.3f} ms (worst {max(got):.3f}; rounds {', '.join(f'{x:.3f}' for x in got)})"


def env_pairs(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--a-env/--b-env want KEY=VALUE, got {item!r}")
        out[key] = value
    return out


def launch_args(server_dir: Path | None, swpool: Path | None, estimate: bool) -> argparse.Namespace:
    argv = ["--estimate"] if estimate else []
    if server_dir:
        argv += ["--server-dir", str(server_dir)]
    if swpool:
        argv += ["--swpool", str(swpool)]
    return bench_parallel_args(argv)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--cases", default="rest1,rest8", help="comma list of: " + ", ".join(CASES))
    for side in ("a", "b"):
        ap.add_argument(f"--{side}-server-dir", type=Path, default=None, help="PYTHONPATH of the server (default server/)")
        ap.add_argument(f"--{side}-swpool", type=Path, default=None, help="default: build/bin/swpool")
        ap.add_argument(f"--{side}-env", action="append", default=[], metavar="KEY=VALUE", help="more SHEARWATER_* settings")
    ap.add_argument("--estimate", action="store_true", help="error estimates on in both (the service's default)")
    ap.add_argument("--warm-pause", type=float, default=loadtest.WARM_PAUSE_S, help="seconds idle after the warm-up load")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    cases = [c for c in a.cases.split(",") if c]
    if unknown := [c for c in cases if c not in CASES]:
        ap.error(f"unknown cases {unknown}")
    work = Path(tempfile.mkdtemp(prefix="sw-loadtest-ab-"))
    services: dict[str, Service] = {}
    rounds: list[dict] = []
    try:
        for side in ("a", "b"):
            launch = launch_args(getattr(a, f"{side}_server_dir"), getattr(a, f"{side}_swpool"), a.estimate)
            services[side] = Service(2, launch, work, name=f"ab-{side}", env_extra=env_pairs(getattr(a, f"{side}_env")))
            services[side].wait_up(time.monotonic() + 60)
        for n, side in enumerate(("a", "b")):  # warm: load, encodings, batches' slots, a calibration in the pause
            loadtest.warm_service(f"http://127.0.0.1:{services[side].port}", pause_s=a.warm_pause if n else 0.0)
        for n in range(a.rounds):
            got = {}
            for case in cases:
                for side in (("a", "b") if n % 2 == 0 else ("b", "a")):
                    r = one(f"http://127.0.0.1:{services[side].port}", case, a.seconds)
                    got[f"{case}/{side}"] = r
                    c = r["cpu_ms_per_frame"]
                    ranks = "+".join(f"{x:.2f}" for x in (c["ranks"] or []))
                    print(f"round {n} {case:7s} {side}: {r['fps']:7.1f} frames/s  p50 {r['p50_ms']:6.1f}  p95 "
                          f"{r['p95_ms']:6.1f} ms  errors {r['errors']}  CPU/frame load test {f2(c['loadtest'])} server "
                          f"{f2(c['server'])} ranks {ranks}  server own p50 {f2(own_ms(r))} ms  "
                          f"load {r['loadavg_before']:.1f}, other work "
                          f"{f2(r['others_cores'])} cores", flush=True)
            rounds.append(got)
    finally:
        for s in services.values():
            s.stop()
        shutil.rmtree(work, ignore_errors=True)
    summary = {}
    if "rest1" in cases and "rest8" in cases:
        for side in ("a", "b"):
            r81 = [g[f"rest8/{side}"]["fps"] / g[f"rest1/{side}"]["fps"] for g in rounds]
            p95 = [g[f"rest8/{side}"]["p95_ms"] / g[f"rest1/{side}"]["p50_ms"] for g in rounds]
            summary[side] = {"rest8_over_rest1": r81, "p95_8_over_p50_1": p95}
            print(f"{side}: 8 against 1 median {statistics.median(r81):.2f}x (rounds "
                  f"{', '.join(f'{x:.2f}' for x in r81)}); 8-client p95 / 1-client p50 median "
                  f"{statistics.median(p95):.1f}x (rounds {', '.join(f'{x:.1f}' for x in p95)})")
    for case in cases:
        ab = [g[f"{case}/b"]["fps"] / g[f"{case}/a"]["fps"] for g in rounds]
        print(f"{case}: b / a frames/s median {statistics.median(ab):.2f} (rounds {', '.join(f'{x:.2f}' for x in ab)})")
        for side in ("a", "b"):  # issue 9's server-time target (p50 of request minus pool round trip), and its CPU
            own = [own_ms(g[f"{case}/{side}"]) for g in rounds]
            cpu = [g[f"{case}/{side}"]["cpu_ms_per_frame"]["server"] for g in rounds]
            print(f"{case} {side}: server own time p50 median {spread(own)}; server CPU per frame median {spread(cpu)}")
            summary.setdefault(side, {})[case] = {"server_own_p50_ms": own, "server_cpu_ms_per_frame": cpu}
    if a.json:
        a.json.write_text(json.dumps({"tool": "scripts/loadtest_ab.py", "git_commit": loadtest.git_commit(),
                                      "args": {k: str(v) for k, v in vars(a).items()}, "rounds": rounds,
                                      "summary": summary}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
