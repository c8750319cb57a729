#!/usr/bin/env python3
"""serial_ab.py: two builds of the serial renderer against each other, one bench_error_vs_time row over another.

The host drifts by up to 30% within minutes, so one build's run and then the other's compare the host's hours.
Here each round runs both builds' `bench_error_vs_time` in turn (the order alternating round by round), each
rendering a baseline row and the row under test in the same process, interleaved by the bench itself, on one
pinned core, fastest of `--repeats` per view (`--min-time`: other processes only ever add time). What is
compared is the row's time over the baseline's in the same process (much steadier than either time alone),
its median over the rounds per build, and B's median over A's. The images are deterministic: each row's RMSE
must be the same in every run of a build (a build whose pixels moved says so).
Usage: .venv/bin/python scripts/serial_ab.py --a BIN --b BIN [--rounds 5] [--dataset cthead]
       [--base "serial ert=1 minop=0"] [--row "serial ert=0.99 minop=0 slice_samples=2 post"] [--repeats 15]
       [--cpu 1] [--json OUT.json]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data"


def parse_rows(text: str) -> dict[str, dict[str, float]]:
    """bench_error_vs_time's table lines: label (words), ms, RMSE, max abs, voxels."""
    rows = {}
    for line in text.splitlines():
        if not line.startswith("  serial "):
            continue
        words = line.split()
        if len(words) < 5:
            continue
        try:
            ms, rmse = float(words[-4]), float(words[-3])
        except ValueError:
            continue
        rows[" ".join(words[:-4])] = {"ms": ms, "rmse": rmse}
    return rows


def run_once(binary: str, args: argparse.Namespace) -> dict[str, dict[str, float]]:
    cmd = ["taskset", "-c", str(args.cpu), binary, "--data", str(args.data), "--datasets", args.dataset,
           "--no-engine", "--rows", args.base, "--rows", args.row, "--repeats", str(args.repeats), "--min-time"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if run.returncode != 0:
        raise SystemExit(f"serial_ab: {binary} failed ({run.returncode}): {run.stderr[-2000:]}")
    rows = parse_rows(run.stdout)
    missing = [r for r in (args.base, args.row) if r not in rows]
    if missing:
        raise SystemExit(f"serial_ab: {binary} printed no row {missing!r} (labels: {sorted(rows)})")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, help="build A's bench_error_vs_time")
    ap.add_argument("--b", required=True, help="build B's bench_error_vs_time")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--dataset", default="cthead")
    ap.add_argument("--base", default="serial ert=1 minop=0", help="the baseline row (the request's default)")
    ap.add_argument("--row", default="serial ert=0.99 minop=0 slice_samples=2 post", help="the row under test")
    ap.add_argument("--repeats", type=int, default=15, help="renders per view and row (the fastest counts)")
    ap.add_argument("--cpu", type=int, default=1, help="the core both runs are pinned to")
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--json", type=Path, help="write the rounds and the summary here")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.repeats < 1:
        ap.error("--rounds and --repeats must be at least 1")

    builds = {"a": args.a, "b": args.b}
    runs: dict[str, list[dict]] = {"a": [], "b": []}
    for r in range(args.rounds):
        for key in (("a", "b") if r % 2 == 0 else ("b", "a")):
            rows = run_once(builds[key], args)
            base, row = rows[args.base], rows[args.row]
            runs[key].append({"round": r, "base_ms": base["ms"], "row_ms": row["ms"], "ratio": row["ms"] / base["ms"],
                              "base_rmse": base["rmse"], "row_rmse": row["rmse"]})
            print(f"round {r} {key}: {args.row} {row['ms']:.2f} ms over {args.base} {base['ms']:.2f} ms = "
                  f"{row['ms'] / base['ms']:.3f}x (RMSE {row['rmse']:.3f})", flush=True)

    summary = {}
    for key, rs in runs.items():
        rmse = {x["row_rmse"] for x in rs}
        summary[key] = {"binary": builds[key], "ratio_median": statistics.median(x["ratio"] for x in rs),
                        "ratio_min": min(x["ratio"] for x in rs), "ratio_max": max(x["ratio"] for x in rs),
                        "base_ms_median": statistics.median(x["base_ms"] for x in rs),
                        "row_ms_median": statistics.median(x["row_ms"] for x in rs),
                        "row_rmse": sorted(rmse), "pixels_steady": len(rmse) == 1}
    summary["b_over_a"] = summary["b"]["ratio_median"] / summary["a"]["ratio_median"]
    for key in ("a", "b"):
        s = summary[key]
        print(f"{key}: {s['ratio_median']:.3f}x at the median ({s['ratio_min']:.3f}-{s['ratio_max']:.3f}), "
              f"{s['row_ms_median']:.2f} over {s['base_ms_median']:.2f} ms, RMSE {s['row_rmse']}")
    print(f"B / A: {summary['b_over_a']:.3f}")
    if args.json:
        settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "json"}
        args.json.write_text(json.dumps({"settings": settings, "rounds": runs, "summary": summary}, indent=1) + "\n")
    return 0 if all(summary[k]["pixels_steady"] for k in ("a", "b")) else 1


if __name__ == "__main__":
    sys.exit(main())
