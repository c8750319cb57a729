#!/usr/bin/env python3
"""loadtest_suite.py: issue 9's load-test runs, one after the other, against one service it starts itself.

Starts the service as a new user would (`python -m app`, P = 2 by default, the server's own settings,
error estimates on) on a free port, warms it (loadtest.warm_service: a short 8-client load, then an idle
pause for rank 0's calibration, so that the first case does not run beside it), then runs scripts/loadtest.py for each case below (cthead
256x256 png, 10 s each): 1/2/4/8/16 REST clients, 64 REST clients ignoring Retry-After, 1/4/16
WebSocket clients dragging, and one WebSocket client dragging a 512x512 view at 60 and at 120 updates/s.
Writes OUT/NAME.json and OUT/NAME.png per case. Then, for issue 9's 8-against-1 ratio, --ratio-rounds
more rounds of one and of eight REST clients (the order alternating between rounds, each as long as a case)
into OUT/rounds.json: one row each is a single pair of runs on a shared machine, the median of interleaved
rounds is the figure. Then scripts/loadtest_report.py writes OUT/README.md and OUT/loadtest.png. Take the
benchmark lock around it: flock /work/helpers/bench.lock ...
Usage: .venv/bin/python scripts/loadtest_suite.py [--out results/loadtest] [--seconds 10] [--cases rest1,rest8]
       [--ratio-rounds 3] [--ranks 2] [--swpool build/bin/swpool] [--server-dir server]
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import loadtest  # noqa: E402
from bench_parallel import Service, parse_args as bench_parallel_args  # noqa: E402  (its service launcher)

COMMON = ["--dataset", "cthead", "--format", "png"]
CASES = {
    "rest1": ["--size", "256x256", "--rest", "1", "--ws", "0"],
    "rest2": ["--size", "256x256", "--rest", "2", "--ws", "0"],
    "rest4": ["--size", "256x256", "--rest", "4", "--ws", "0"],
    "rest8": ["--size", "256x256", "--rest", "8", "--ws", "0"],
    "rest16": ["--size", "256x256", "--rest", "16", "--ws", "0"],
    "rest64-ignore": ["--size", "256x256", "--rest", "64", "--ws", "0", "--retry-after", "ignore"],
    "ws1-512": ["--rest", "0", "--ws", "1", "--size", "512x512", "--ws-hz", "60"],
    "ws1-512-120hz": ["--rest", "0", "--ws", "1", "--size", "512x512", "--ws-hz", "120"],
    "ws1": ["--size", "256x256", "--rest", "0", "--ws", "1"],
    "ws4": ["--size", "256x256", "--rest", "0", "--ws", "4"],
    "ws16": ["--size", "256x256", "--rest", "0", "--ws", "16"],
}


RATIO_CASES = ("rest1", "rest8")  # issue 9: eight clients' total frames/s against one client's


def ratio_rounds(url: str, rounds: int, seconds: float) -> dict:
    """`rounds` rounds of RATIO_CASES (the order alternating), each run's totals; the ratio per round."""
    out = []
    for n in range(rounds):
        got = {}
        for case in (RATIO_CASES if n % 2 == 0 else RATIO_CASES[::-1]):
            args = loadtest.parse_args(["--url", url, "--seconds", f"{seconds:g}", *COMMON, *CASES[case]])
            res = loadtest.run(loadtest.run_load(args), args.loop)
            got[case] = {"fps": res["total"]["fps"], "p50_ms": res["total"]["latency_ms"]["p50"],
                         "p95_ms": res["total"]["latency_ms"]["p95"], "errors": res["errors"]["total"],
                         "others_cores": (res.get("cpu") or {}).get("others_cores"),
                         "loadavg_before": res["machine"]["loadavg_before"][0]}
            print(f"ratio round {n} {case}: {got[case]['fps']:.1f} frames/s, p95 {got[case]['p95_ms']:.1f} ms, "
                  f"errors {got[case]['errors']}", flush=True)
        got["rest8_over_rest1"] = got["rest8"]["fps"] / got["rest1"]["fps"]
        got["p95_8_over_p50_1"] = got["rest8"]["p95_ms"] / got["rest1"]["p50_ms"]
        out.append(got)
    return {"tool": "scripts/loadtest_suite.py", "what": "rest8 against rest1, interleaved rounds",
            "git_commit": loadtest.git_commit(), "seconds": seconds, "rounds": out}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results/loadtest")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--cases", default=",".join(CASES), help="comma list of: " + ", ".join(CASES))
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--swpool", type=Path, default=None, help="default: build/bin/swpool")
    ap.add_argument("--server-dir", type=Path, default=None, help="PYTHONPATH of the server (default server/)")
    ap.add_argument("--pause", type=float, default=2.0, help="seconds between cases")
    ap.add_argument("--ratio-rounds", type=int, default=3,
                    help="interleaved rounds of rest1 and rest8 after the cases, into OUT/rounds.json (0: none)")
    ap.add_argument("--warm-pause", type=float, default=loadtest.WARM_PAUSE_S,
                    help="seconds idle after the warm-up load, before the first case (loadtest.warm_service); "
                         "negative: no warm-up")
    ap.add_argument("--no-report", action="store_true", help="do not run loadtest_report.py")
    ap.add_argument("--keep-logs", action="store_true", help="keep the service's folder (its server log) and say where")
    a = ap.parse_args()
    cases = [c for c in a.cases.split(",") if c]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"unknown cases {unknown}")
    launch_argv = ["--estimate"]  # the service's defaults: error estimates on
    if a.swpool:
        launch_argv += ["--swpool", str(a.swpool)]
    if a.server_dir:
        launch_argv += ["--server-dir", str(a.server_dir)]
    launch = bench_parallel_args(launch_argv)
    work = Path(tempfile.mkdtemp(prefix="sw-loadtest-suite-"))
    svc = Service(a.ranks, launch, work, name="loadtest-suite")
    try:
        svc.wait_up(time.monotonic() + 60)
        url = f"http://127.0.0.1:{svc.port}"
        if a.warm_pause >= 0:
            print(f"== warm-up: {loadtest.WARM_CLIENTS} REST clients for {loadtest.WARM_SECONDS:g} s, "
                  f"then {a.warm_pause:g} s idle (not recorded)", flush=True)
            loadtest.warm_service(url, pause_s=a.warm_pause)
        a.out.mkdir(parents=True, exist_ok=True)
        for n, case in enumerate(cases):
            if n:
                time.sleep(a.pause)
            argv = ["--url", url, "--seconds", f"{a.seconds:g}", *COMMON, *CASES[case],
                    "--json", str(a.out / f"{case}.json"), "--plot", str(a.out / f"{case}.png")]
            print(f"== {case}: scripts/loadtest.py {' '.join(argv)}", flush=True)
            loadtest.main(argv)
        if a.ratio_rounds > 0:
            print(f"== {a.ratio_rounds} interleaved rounds of {' and '.join(RATIO_CASES)}", flush=True)
            rounds = ratio_rounds(url, a.ratio_rounds, a.seconds)
            (a.out / "rounds.json").write_text(json.dumps(rounds, indent=1))
    finally:
        svc.stop()
        if a.keep_logs:
            print(f"service folder kept: {work}", flush=True)
        else:
            shutil.rmtree(work, ignore_errors=True)
    if not a.no_report:
        subprocess.run([sys.executable, str(ROOT / "scripts/loadtest_report.py"), "--dir", str(a.out)], check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
