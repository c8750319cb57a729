#!/usr/bin/env python3
"""reliability_probe_gaps.py: the four faults the issue 10 audit of 2026-12-23 found, tried against a running service.

  A  a 254 KiB raw .gz upload (512x512x1024 uint8 zeros) rendered at once: its first frame ran past the flat
     render_timeout_s and the pool was restarted under every client (supervisor.Supervisor.budget)
  B  one 8192x8192 float frame (1 GiB) while /health is polled: the heartbeat waited behind the reply and a healthy
     pool was restarted (the pings' own DEALER)
  C  a request on a non-loopback address of this host with `Host: localhost` (only when the service listens on
     every address: `uvicorn app.main:app --host 0.0.0.0`; guard.exposed_local_address)
  D  SIGKILL of the server: does the pool go with it (setpriv --pdeathsig)? Only with --kill-server, last.

Writes results/reliability/gaps.json; results/reliability.md quotes it.
Usage: .venv/bin/python scripts/reliability_probe_gaps.py --url http://127.0.0.1:PORT [--kill-server] [--out FILE]
"""
from __future__ import annotations

import argparse
import gzip
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT / "server"))
import loadtest  # noqa: E402  (the service's processes through /proc)
from app.supervisor import alive, descendants  # noqa: E402


def pool_state(c: httpx.Client) -> dict[str, Any]:
    return c.get("/health").json()["pool"]


def watch_health(url: str, done: threading.Event, polls: list) -> None:
    with httpx.Client(timeout=10) as h:
        while not done.is_set():
            t = time.monotonic()
            r = h.get(url + "/health")
            polls.append((t, r.status_code, r.json()["pool"].get("last_heartbeat_s")))
            time.sleep(0.1)


def probe_a(c: httpx.Client) -> dict[str, Any]:
    before = pool_state(c)
    zeros = gzip.compress(b"\0" * (512 * 512 * 1024), 9)
    meta = {"dims": [512, 512, 1024], "dtype": "uint8", "compression": "gzip"}
    t0 = time.monotonic()
    up = c.post("/datasets", data={"name": "gaps-gzraw"},
                files={"file": ("v.raw", zeros), "sidecar": ("v.json", json.dumps(meta).encode())})
    r = c.post("/render", json={"dataset": "gaps-gzraw", "width": 64, "height": 64})
    took = time.monotonic() - t0
    load = c.get(f"/progress/{up.json()['load_progress_id']}").json() if up.status_code == 201 else {}
    after = pool_state(c)
    c.delete("/datasets/gaps-gzraw")
    return {"tried": f"raw .gz of {len(zeros) >> 10} KiB (512x512x1024 uint8), uploaded and rendered at once",
            "upload_status": up.status_code, "render_status": r.status_code, "answered_s": round(took, 1),
            "load": load.get("message"), "server_timing": r.headers.get("server-timing"),
            "error": None if r.status_code == 200 else r.json().get("error"),
            "pool_restarts": after["restarts"] - before["restarts"]}


def probe_b(c: httpx.Client, url: str) -> dict[str, Any]:
    before = pool_state(c)
    polls: list = []
    done = threading.Event()
    poller = threading.Thread(target=watch_health, args=(url, done, polls))
    poller.start()
    t0 = time.monotonic()
    try:
        r = c.post("/render", json={"dataset": "cthead", "width": 8192, "height": 8192, "format": "float"})
        took = time.monotonic() - t0
        time.sleep(7)  # two heartbeat timeouts: a restart the frame caused would be under way
    finally:
        done.set()
        poller.join()
    after = pool_state(c)
    during = [p for p in polls if p[0] >= t0]
    return {"tried": "POST /render 8192x8192 float (1 GiB) while /health is polled every 0.1 s",
            "status": r.status_code, "reply_bytes": len(r.content), "answered_s": round(took, 1),
            "health_polls": len(during), "health_not_ok": sum(1 for p in during if p[1] != 200),
            "worst_last_heartbeat_s": max((p[2] or 0 for p in during), default=None),
            "pool_restarts": after["restarts"] - before["restarts"]}


def public_address() -> str | None:
    out = subprocess.run(["ip", "-4", "-o", "addr"], capture_output=True, text=True).stdout
    return next((ln.split()[3].split("/")[0] for ln in out.splitlines() if not ln.split()[3].startswith("127.")), None)


def probe_c(url: str) -> dict[str, Any]:
    address, port = public_address(), url.rstrip("/").rsplit(":", 1)[1]
    if address is None:
        return {"tried": "request on a non-loopback address", "outcome": "this host has none"}
    try:
        r = httpx.get(f"http://{address}:{port}/datasets", headers={"Host": "localhost"}, timeout=5)
        return {"tried": f"GET /datasets on {address}:{port} with Host: localhost", "status": r.status_code,
                "error": r.json().get("error") if r.status_code != 200 else None}
    except httpx.TransportError as e:
        return {"tried": f"GET /datasets on {address}:{port}", "outcome": f"not listening there ({type(e).__name__})"}


def probe_d(c: httpx.Client, url: str) -> dict[str, Any]:
    server = loadtest.server_pid_for(url)
    mpirun = pool_state(c)["pid"]
    pool = [mpirun, *descendants(mpirun)]
    t0 = time.monotonic()
    os.kill(server, signal.SIGKILL)
    while time.monotonic() - t0 < 15 and any(alive(p) for p in pool):
        time.sleep(0.05)
    left = [p for p in pool if alive(p)]
    gone = time.monotonic() - t0
    for p in left:
        os.kill(p, signal.SIGKILL)
    return {"tried": "SIGKILL of the server process", "pool_processes": len(pool), "left_after_15_s": len(left),
            "pool_gone_s": None if left else round(gone, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", required=True)
    ap.add_argument("--kill-server", action="store_true", help="end with probe D (the service is gone after it)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "reliability" / "gaps.json")
    args = ap.parse_args(argv)
    url = args.url.rstrip("/")
    results: dict[str, Any] = {}
    with httpx.Client(base_url=url, timeout=300) as c:
        for key, run in (("A", lambda: probe_a(c)), ("B", lambda: probe_b(c, url)), ("C", lambda: probe_c(url))):
            results[key] = run()
            print(key, json.dumps(results[key])[:400], flush=True)
            deadline = time.monotonic() + 120
            while c.get("/health").status_code != 200 and time.monotonic() < deadline:
                time.sleep(0.5)
        if args.kill_server:
            results["D"] = probe_d(c, url)
            print("D", json.dumps(results["D"]), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"url": url, "commit": loadtest.git_commit(), "probes": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
