#!/usr/bin/env python3
"""bench_blend.py: frame time of each blend mode against composite (issue 12), serial swrender, one core.

Rounds interleave the modes (composite, mip, minip, average, then again), so a busy machine slows them
alike. Per mode and data set: the median frame (composite + warp, the projection's classification
included) over an orbit's frames that did not encode, its ratio to composite's in the same round
(median over rounds, with the worst and best round), the median encoding (the first frame of each
principal axis) and the samples composited. Writes results/bench/blend.{json,md}.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "server"))
from app.names import BLEND_MODES as MODES  # noqa: E402
SETS = [("cthead", REPO / "data" / "cthead.json", "ct-bone"),
        ("mrbrain", REPO.parent / "shared" / "data" / "mrbrain.json", "mr-brain")]


def run(swrender: Path, path: Path, tf: str, mode: str, size: int, views: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run(["taskset", "-c", "1", str(swrender), str(path), "--tf", tf, "--blend", mode,
                              "--size", f"{size}x{size}", "--orbit", str(views), "--elevation", "20", "--json",
                              "--out", f"{tmp}/o.png"], check=True, capture_output=True, text=True).stdout
    rep = json.loads(out)
    frames = [v["composite_ms"] + v["warp_ms"] for v in rep["views"] if v["encode_ms"] == 0]
    encodes = [v["encode_ms"] for v in rep["views"] if v["encode_ms"] > 0]
    return {"frame_ms": statistics.median(frames), "encode_ms": statistics.median(encodes),
            "samples": statistics.median(v["voxels_composited"] for v in rep["views"])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--swrender", type=Path, default=REPO / "build" / "bin" / "swrender")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--views", type=int, default=24)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--out", type=Path, default=REPO / "results" / "bench" / "blend")
    a = ap.parse_args()
    rounds = []
    for r in range(a.rounds):
        row = {}
        for name, path, tf in SETS:
            row[name] = {m: run(a.swrender, path, tf, m, a.size, a.views) for m in MODES}
        rounds.append(row)
        print(f"round {r + 1}/{a.rounds} done", flush=True)
    table = []
    for name, _, tf in SETS:
        for m in MODES:
            ratios = [rd[name][m]["frame_ms"] / rd[name]["composite"]["frame_ms"] for rd in rounds]
            table.append({"dataset": name, "tf": tf, "blend": m,
                          "frame_ms": statistics.median(rd[name][m]["frame_ms"] for rd in rounds),
                          "ratio": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
                          "encode_ms": statistics.median(rd[name][m]["encode_ms"] for rd in rounds),
                          "samples": statistics.median(rd[name][m]["samples"] for rd in rounds)})
    a.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"command": "scripts/bench_blend.py", "rounds": a.rounds, "views": a.views, "size": a.size,
            "elevation": 20, "cpu": "taskset -c 1 (one core, shared machine)"}
    a.out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": table, "rounds": rounds}, indent=1))
    lines = [f"# Blend modes against composite (serial swrender, {a.size}x{a.size}, {a.views}-view orbit at "
             f"elevation 20, {a.rounds} interleaved rounds, one core)", "",
             "| data set | TF | blend | frame ms (median) | x composite (median, worst..best round) | encode ms | "
             "samples |", "|---|---|---|---|---|---|---|"]
    for t in table:
        lines.append(f"| {t['dataset']} | {t['tf']} | {t['blend']} | {t['frame_ms']:.2f} | {t['ratio']:.2f} "
                     f"({t['ratio_max']:.2f}..{t['ratio_min']:.2f}) | {t['encode_ms']:.0f} | {t['samples']:.0f} |")
    a.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
