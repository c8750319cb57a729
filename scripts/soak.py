#!/usr/bin/env python3
"""soak.py: the running Shearwater service under the load-test mix for a long time (issue 10), sampling
the memory and open files of every process, to show what grows.

The load is scripts/loadtest.py's own clients (imported, not copied): --rest REST clients orbiting back
to back and --ws WebSocket clients dragging, for --seconds (default 600). Beside them, every --churn-s
seconds one upload of a small volume, a render of it and its DELETE (what the server and the pool keep
per data set must go away again). Every --sample-s seconds: the resident set (VmRSS) and the open file
descriptors (/proc/PID/fd) of the server, mpirun and every swpool rank (the ranks are found again at each
sample: a restarted pool shows as a new pid), plus the upload folder's file count.

Growth per minute is the least-squares slope of each series over the run after --settle-s (the first
samples include the data set's load, classification and the buffers' first allocation). Writes
results/soak/soak.json (every sample and figure), soak.md (a table) and soak.png (the series over time).

Usage: .venv/bin/python scripts/soak.py [--url http://127.0.0.1:8000] [--seconds 600] [--rest 4] [--ws 2]
       [--sample-s 5] [--churn-s 30] [--out results/soak]
"""
from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import loadtest  # noqa: E402  (the load-test clients and the /proc helpers)


def fd_count(pid: int) -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def sample(server_pid: int, mpirun_hint: int | None, t0: float, upload_dir: Path | None) -> dict[str, Any]:
    """One sample: rss and fds of the server, mpirun and each rank."""
    mpirun, ranks = loadtest.pool_pids(server_pid, mpirun_hint)

    def one(pid: int | None) -> dict[str, Any] | None:
        if pid is None:
            return None
        m = loadtest.mem_status(pid) or {}
        return {"pid": pid, "rss_bytes": m.get("VmRSS"), "fds": fd_count(pid)}

    out = {"t": time.perf_counter() - t0, "server": one(server_pid), "mpirun": one(mpirun),
           "ranks": [dict(one(p), rank=loadtest.rank_of(p)) for p in ranks]}
    if upload_dir is not None:
        try:
            out["upload_files"] = sum(1 for _ in upload_dir.iterdir())
        except OSError:
            out["upload_files"] = None
    return out


async def sampler(args, server_pid: int, mpirun_hint: int | None, t0: float, deadline: float,
                  samples: list[dict[str, Any]], upload_dir: Path | None) -> None:
    while True:
        samples.append(sample(server_pid, mpirun_hint, t0, upload_dir))
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        await asyncio.sleep(min(args.sample_s, left))


def churn_volume() -> bytes:
    vol = (np.arange(48 * 40 * 32) % 251).astype(np.uint8)
    return vol.tobytes()


async def churn(args, t0: float, deadline: float, log: list[dict[str, Any]]) -> None:
    """Every churn_s: upload, render, delete one small data set; each step's status is logged."""
    sidecar = json.dumps({"dims": [48, 40, 32], "dtype": "uint8", "spacing": [1, 1, 1]}).encode()
    data = churn_volume()
    async with httpx.AsyncClient(base_url=args.url, timeout=60, headers=args.headers) as c:
        k = 0
        while time.perf_counter() + args.churn_s < deadline:
            await asyncio.sleep(args.churn_s)
            k += 1
            entry: dict[str, Any] = {"t": time.perf_counter() - t0}
            try:
                r = await c.post("/datasets", files={"file": ("soak.raw", io.BytesIO(data)),
                                                     "sidecar": ("soak.json", io.BytesIO(sidecar))},
                                 data={"name": f"soak-{k}"})
                entry["upload"] = r.status_code
                name = r.json()["dataset"]["name"] if r.status_code == 201 else None
                if name:
                    r = await c.post("/render", json={"dataset": name, "width": 128, "height": 128})
                    entry["render"] = r.status_code
                    r = await c.delete(f"/datasets/{name}")
                    entry["delete"] = r.status_code
            except httpx.HTTPError as e:
                entry["error"] = type(e).__name__
            log.append(entry)


def slope_per_min(points: list[tuple[float, float]]) -> float | None:
    """Least-squares slope (units per minute) of (t seconds, value) points."""
    pts = [(t, v) for t, v in points if v is not None]
    if len(pts) < 3:
        return None
    t = np.array([p[0] for p in pts]) / 60.0
    v = np.array([p[1] for p in pts], dtype=float)
    return float(np.polyfit(t, v, 1)[0])


def series(samples: list[dict[str, Any]]) -> dict[str, dict[str, list[tuple[float, float]]]]:
    """process label -> {"rss_bytes": [(t, v)], "fds": [(t, v)]}; ranks by rank number, the pid noted on change."""
    out: dict[str, dict[str, list[tuple[float, float]]]] = {}

    def add(label: str, proc: dict[str, Any] | None, t: float) -> None:
        if not proc:
            return
        s = out.setdefault(label, {"rss_bytes": [], "fds": [], "pids": []})
        s["rss_bytes"].append((t, proc["rss_bytes"]))
        s["fds"].append((t, proc["fds"]))
        if not s["pids"] or s["pids"][-1] != proc["pid"]:
            s["pids"].append(proc["pid"])

    for smp in samples:
        add("server", smp["server"], smp["t"])
        add("mpirun", smp["mpirun"], smp["t"])
        for r in smp["ranks"]:
            add(f"rank {r['rank']}", r, smp["t"])
    return out


def figures(samples: list[dict[str, Any]], settle_s: float) -> dict[str, dict[str, Any]]:
    out = {}
    for label, s in series(samples).items():
        row: dict[str, Any] = {"pids": s["pids"]}
        for key in ("rss_bytes", "fds"):
            pts = [(t, v) for t, v in s[key] if v is not None]
            late = [(t, v) for t, v in pts if t >= settle_s]
            vals = [v for _, v in pts]
            row[key] = {"first": vals[0] if vals else None, "at_settle": late[0][1] if late else None,
                        "last": vals[-1] if vals else None, "min": min(vals) if vals else None,
                        "max": max(vals) if vals else None, "median": statistics.median(vals) if vals else None,
                        "growth_per_min": slope_per_min(late)}
        out[label] = row
    return out


def write_md(res: dict[str, Any], path: Path) -> None:
    a = res["args"]
    lines = [f"# Soak: {a['seconds']:.0f} s of the load-test mix ({a['rest']} REST orbiting, {a['ws']} WebSocket "
             f"dragging, one upload + render + DELETE every {a['churn_s']:g} s), sampled every {a['sample_s']:g} s",
             "", f"Command: `{res['command']}` (the service running; commit {res.get('commit')}).", "",
             f"Frames: {res['frames']['rest']} REST, {res['frames']['ws']} WebSocket; errors: {res['errors'] or 'none'}; "
             f"churn cycles: {len(res['churn'])} ({res['churn_failed']} with a step not 2xx); "
             f"pool restarts during the run: {res['pool_restarts']}.", "",
             f"Growth is the least-squares slope after the first {a['settle_s']:g} s.", "",
             "| process | RSS first | RSS after settle | RSS last | RSS max | RSS growth / min | fds first | fds last | "
             "fds max | fds growth / min |", "|---|---|---|---|---|---|---|---|---|---|"]

    def mib(v):
        return "-" if v is None else f"{v / 2**20:.1f} MiB"

    def kib_min(v):
        return "-" if v is None else f"{v / 1024:+.1f} KiB"

    def num(v, fmt="{:.0f}"):
        return "-" if v is None else fmt.format(v)

    for label, f in res["figures"].items():
        r, d = f["rss_bytes"], f["fds"]
        lines.append(f"| {label} | {mib(r['first'])} | {mib(r['at_settle'])} | {mib(r['last'])} | {mib(r['max'])} | "
                     f"{kib_min(r['growth_per_min'])} | {num(d['first'])} | {num(d['last'])} | {num(d['max'])} | "
                     f"{num(d['growth_per_min'], '{:+.2f}')} |")
    worst = max(res["figures"].items(), key=lambda kv: kv[1]["rss_bytes"]["growth_per_min"] or 0)
    best = min(res["figures"].items(), key=lambda kv: kv[1]["rss_bytes"]["growth_per_min"] or 0)
    lines += ["", f"Largest RSS growth: {worst[0]}, {kib_min(worst[1]['rss_bytes']['growth_per_min'])} per minute; "
                  f"smallest: {best[0]}, {kib_min(best[1]['rss_bytes']['growth_per_min'])} per minute.", "",
              "![RSS and open files over time](soak.png)", ""]
    path.write_text("\n".join(lines))


def plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for label, s in series(res["samples"]).items():
        pts = [(t, v) for t, v in s["rss_bytes"] if v is not None]
        ax1.plot([t / 60 for t, _ in pts], [v / 2**20 for _, v in pts], label=label)
        pts = [(t, v) for t, v in s["fds"] if v is not None]
        ax2.plot([t / 60 for t, _ in pts], [v for _, v in pts], label=label)
    ax1.set_ylabel("RSS (MiB)")
    ax2.set_ylabel("open file descriptors")
    ax2.set_xlabel("minutes")
    ax1.legend(fontsize=8)
    ax1.set_title("soak: " + res["title"], fontsize=9)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


async def run(args) -> dict[str, Any]:
    h0 = await loadtest.health(args.url)
    if h0 is None:
        raise SystemExit(f"no service at {args.url} (GET /health failed)")
    server_pid = args.server_pid or loadtest.server_pid_for(args.url)
    if server_pid is None:
        raise SystemExit("the server's process was not found (a local service is needed; --server-pid)")
    mpirun_hint = (h0.get("pool") or {}).get("pid")
    await loadtest.warm_up(args)
    rest = [loadtest.Stats("rest", i, i * 360.0 / max(1, args.rest)) for i in range(args.rest)]
    wss = [loadtest.Stats("ws", i, i * 360.0 / max(1, args.ws) + 180.0 / max(1, args.ws)) for i in range(args.ws)]
    samples: list[dict[str, Any]] = []
    churn_log: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    deadline = t0 + args.seconds
    await asyncio.gather(
        sampler(args, server_pid, mpirun_hint, t0, deadline, samples, args.upload_dir),
        churn(args, t0, deadline, churn_log) if args.churn_s > 0 else asyncio.sleep(0),
        *[loadtest.rest_client(s, args, t0, deadline) for s in rest],
        *[loadtest.ws_client(s, args, t0, deadline) for s in wss])
    samples.append(sample(server_pid, mpirun_hint, t0, args.upload_dir))
    h1 = await loadtest.health(args.url)
    errors: dict[str, int] = {}
    for s in rest + wss:
        for (status, code), n in s.errors.items():
            errors[f"{s.kind} {status} {code}"] = errors.get(f"{s.kind} {status} {code}", 0) + n
    return {
        "title": f"{args.seconds:.0f} s, {args.rest} REST + {args.ws} WS, {args.dataset} {args.width}x{args.height}",
        "command": "scripts/soak.py " + " ".join(sys.argv[1:]),
        "commit": loadtest.git_commit(),
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k not in ("headers", "token")},
        "frames": {"rest": sum(len(s.frames) for s in rest), "ws": sum(len(s.frames) for s in wss)},
        "errors": errors,
        "churn": churn_log,
        "churn_failed": sum(1 for e in churn_log if "error" in e or any(
            isinstance(v, int) and not 200 <= v < 300 for k, v in e.items() if k != "t")),
        "pool_restarts": ((h1 or {}).get("pool") or {}).get("restarts", 0) - (h0.get("pool") or {}).get("restarts", 0),
        "figures": figures(samples, args.settle_s),
        "samples": samples,
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--sample-s", type=float, default=5.0, help="seconds between samples")
    ap.add_argument("--settle-s", type=float, default=60.0, help="growth is fitted after this many seconds")
    ap.add_argument("--churn-s", type=float, default=30.0, help="upload + render + DELETE every so often (0: none)")
    ap.add_argument("--upload-dir", type=Path, default=ROOT / "var" / "datasets",
                    help="the service's upload folder (its file count is sampled)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "soak")
    own, rest = ap.parse_known_args(argv)
    args = loadtest.parse_args(_merge(["--rest", "4", "--ws", "2"], rest) + ["--seconds", str(own.seconds)])
    for k, v in vars(own).items():
        setattr(args, k, v)
    return args


def _merge(defaults: list[str], given: list[str]) -> list[str]:
    """loadtest options: the soak's defaults (--rest 4 --ws 2) unless given."""
    names = {a.split("=")[0] for a in given if a.startswith("--")}
    out = []
    for opt, val in zip(defaults[::2], defaults[1::2]):
        if opt not in names:
            out += [opt, val]
    return out + given


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    res = asyncio.run(run(args))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "soak.json").write_text(json.dumps(res, indent=1, default=str) + "\n")
    write_md(res, args.out / "soak.md")
    plot(res, args.out / "soak.png")
    print((args.out / "soak.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
