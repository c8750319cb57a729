#!/usr/bin/env python3
"""reliability_probe.py: issue 10's attacks tried again against a running local service, as the code stands.

Each probe sends what the issue describes (items 1-4 and 7-10; 5, 6 and 12 are looked up on this host)
and records what came back and what it cost (HTTP status and error body, the server's and the ranks'
peak RSS growth, bytes written). Writes results/reliability/probes.json; results/reliability.md quotes it.
Probes that store something delete it again (DELETE /datasets/{name}). POST /pool restarts the pool.

Usage: .venv/bin/python scripts/reliability_probe.py --url http://127.0.0.1:PORT [--upload-dir DIR] [--out FILE]
"""
from __future__ import annotations

import argparse
import gzip
import io
import json
import os
import struct
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import loadtest  # noqa: E402  (the service's processes through /proc)


def hwm(pid: int | None) -> int | None:
    return (loadtest.mem_status(pid) or {}).get("VmHWM") if pid else None


def rss(pid: int | None) -> int | None:
    return (loadtest.mem_status(pid) or {}).get("VmRSS") if pid else None


class Probe:
    def __init__(self, url: str, upload_dir: Path | None):
        self.url = url.rstrip("/")
        self.c = httpx.Client(base_url=self.url, timeout=120)
        self.server = loadtest.server_pid_for(self.url)
        self.upload_dir = upload_dir
        self.results: list[dict[str, Any]] = []

    def ranks(self) -> list[int]:
        pid = self.c.get("/health").json()["pool"]["pid"]
        return loadtest.pool_pids(self.server, pid)[1]

    def record(self, item: str, tried: str, r: httpx.Response | None, **figures) -> None:
        body: Any = None
        if r is not None:
            try:
                body = r.json().get("error", r.json())
            except ValueError:
                body = r.text[:200]
        self.results.append({"item": item, "tried": tried, "status": r.status_code if r is not None else None,
                             "body": body, **figures})
        print(f"{item}: {tried} -> {r.status_code if r is not None else '-'} {json.dumps(body)[:160]} {figures}")

    def costed(self, fn):
        """Runs fn(); returns (its result, the server's peak RSS growth, the largest rank's) in MiB."""
        ranks = self.ranks()
        for pid in [self.server] + ranks:  # the peak since now (as root: VmHWM := VmRSS)
            Path(f"/proc/{pid}/clear_refs").write_text("5")
        s0, r0 = rss(self.server), [rss(p) for p in ranks]
        out = fn()
        s1, r1 = hwm(self.server), [hwm(p) for p in ranks]
        grow = lambda a, b: None if a is None or b is None else round((b - a) / 2**20, 1)  # noqa: E731
        return out, grow(s0, s1), max((grow(a, b) or 0 for a, b in zip(r0, r1)), default=None)

    def wait_up(self, timeout: float = 120) -> None:
        deadline = time.monotonic() + timeout
        while self.c.get("/health").status_code != 200:
            assert time.monotonic() < deadline, "the pool did not come back"
            time.sleep(0.2)

    def delete(self, r: httpx.Response) -> None:
        if r.status_code == 201:
            self.c.delete(f"/datasets/{r.json()['dataset']['name']}")

    def upload(self, files, name: str | None = None) -> httpx.Response:
        return self.c.post("/datasets", files=files, data={"name": name} if name else {})


def raw_files(data: bytes, meta: dict[str, Any]) -> dict[str, Any]:
    return {"file": ("v.raw", data), "sidecar": ("v.json", json.dumps(meta).encode())}


def nifti_header(dims, datatype=64, bitpix=64) -> bytes:
    h = bytearray(352)
    struct.pack_into("<i", h, 0, 348)
    struct.pack_into("<8h", h, 40, 3, *dims, 1, 1, 1, 1)
    struct.pack_into("<hh", h, 70, datatype, bitpix)
    struct.pack_into("<f", h, 108, 352.0)  # vox_offset
    struct.pack_into("<8f", h, 76, 1, 1, 1, 1, 1, 1, 1, 1)
    h[344:348] = b"n+1\x00"
    return bytes(h[:368]) if len(h) >= 368 else bytes(h) + b"\0" * (368 - len(h))


def run(p: Probe) -> None:
    # 1. Origin, Host, POST /pool
    r = p.c.post("/datasets", headers={"Origin": "https://evil.example"}, files={"file": ("x.nrrd", b"NRRD0004\n")})
    p.record("1", "cross-origin POST /datasets (Origin: https://evil.example)", r)
    r = p.c.get("/presets", headers={"Host": "evil.example"})
    p.record("1", "GET /presets with Host: evil.example (DNS rebinding)", r)
    try:
        with connect(p.url.replace("http://", "ws://") + "/ws", additional_headers={"Origin": "https://evil.example"}):
            p.record("1", "cross-origin /ws", None, outcome="accepted")
    except Exception as e:  # noqa: BLE001 - refused at the handshake
        p.record("1", "cross-origin /ws", None, outcome=f"refused: {e}")
    r1 = p.c.post("/pool", json={})
    r2 = p.c.post("/pool", json={})
    p.record("1", "POST /pool twice in a row (the second within pool_restart_interval_s)", r2,
             first_status=r1.status_code, retry_after=r2.headers.get("retry-after"))
    p.wait_up()
    # 2. a 368-byte NIfTI claiming 1024x1024x512 float64
    (r, s, k) = p.costed(lambda: p.upload({"file": ("x.nii", nifti_header((1024, 1024, 512)))}))
    p.record("2", "368-byte NIfTI claiming 1024x1024x512 float64", r, server_hwm_growth_mib=s)
    # 3. decompression: a gzip NRRD whose stream inflates past its declared size, and one within it
    header = b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 64 64 64\nencoding: gzip\n\n"
    bomb = header + gzip.compress(b"\0" * (256 << 20), 9)
    (r, s, k) = p.costed(lambda: p.upload({"file": ("b.nrrd", bomb)}))
    p.record("3", f"gzip NRRD of {len(bomb) >> 10} KiB declaring 64^3 (256 KiB) that inflates to 256 MiB", r,
             server_hwm_growth_mib=s)
    header = b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 512 512 1024\nencoding: gzip\n\n"
    big = header + gzip.compress(b"\0" * (256 << 20), 9)
    before = sum(f.stat().st_size for f in p.upload_dir.iterdir()) if p.upload_dir else None
    (r, s, k) = p.costed(lambda: p.upload({"file": ("big.nrrd", big)}))
    after = sum(f.stat().st_size for f in p.upload_dir.iterdir()) if p.upload_dir else None
    p.record("3", f"gzip NRRD of {len(big) >> 10} KiB declaring and holding 512x512x1024 uint8 (256 MiB)", r,
             server_hwm_growth_mib=s, upload_folder_growth_mib=None if before is None else round((after - before) / 2**20, 1))
    p.delete(r)
    zeros = gzip.compress(b"\0" * (256 << 20), 9)
    r = p.upload(raw_files(zeros, {"dims": [512, 512, 1024], "dtype": "uint8", "compression": "gzip"}), "gzraw")
    t0 = time.monotonic()
    (r2, s, k) = p.costed(lambda: p.c.post("/render", json={"dataset": "gzraw", "width": 64, "height": 64}))
    p.record("3", f"raw .gz of {len(zeros) >> 10} KiB (256 MiB uint8 zeros), uploaded then rendered", r2,
             upload_status=r.status_code, rank_hwm_growth_mib=k, answered_s=round(time.monotonic() - t0, 1))
    p.delete(r)
    p.wait_up()  # a load over load_timeout_s restarts the pool
    # 4. one 100-byte request for an 8192x8192 float frame
    huge = {"dataset": "cthead", "width": 8192, "height": 8192, "format": "float"}
    (r, s, k) = p.costed(lambda: p.c.post("/render", json=huge))
    ranks = p.ranks()
    p.record("4", "POST /render {width: 8192, height: 8192, format: float} at the default memory limit", r,
             server_hwm_growth_mib=s, rank_hwm_growth_mib=k, reply_bytes=len(r.content),
             rank_rss_after_mib=[round((rss(x) or 0) / 2**20) for x in ranks])
    r = p.c.post("/render", json={"dataset": "cthead", "width": 64, "height": 64})
    time.sleep(2.5)  # the status /health reports is refreshed in the background
    p.c.get("/health")
    time.sleep(0.5)
    status = p.c.get("/health").json()
    p.record("4", "after it, one 64x64 frame; /health data sets", r, datasets=status.get("datasets"),
             rank_rss_after_mib=[round((rss(x) or 0) / 2**20) for x in ranks])
    # 7. error bodies
    r = p.upload({"file": ("x.nii", nifti_header((64, 64, 64), 16, 32))})
    p.record("7", "truncated NIfTI (header only)", r)
    r = p.c.post("/render", json={"dataset": "no-such-set"})
    p.record("7", "render of an unknown data set (does the body list the others?)", r)
    # 8. names and NaN
    vol = np.zeros((8, 8, 8), np.uint8).tobytes()
    for name in ("a..b", "x\n"):
        r = p.upload(raw_files(vol, {"dims": [8, 8, 8], "dtype": "uint8"}), name)
        p.record("8", f"upload named {name!r}", r)
        p.delete(r)
    nan = np.full((8, 8, 8), np.nan, np.float32).tobytes()
    r = p.upload(raw_files(nan, {"dims": [8, 8, 8], "dtype": "float32"}), "allnan")
    p.record("8", "all-NaN float32 upload", r)
    p.delete(r)
    # 9. nesting
    deep = b"[" * 100000 + b"]" * 100000
    r = p.upload({"file": ("v.raw", vol), "sidecar": ("v.json", deep)})
    p.record("9", "raw upload with a sidecar nested 100000 levels deep", r)
    with connect(p.url.replace("http://", "ws://") + "/ws", max_size=None) as ws:
        ws.send('{"type": "view", "view": ' + "[" * 100000 + "]" * 100000 + "}")
        try:
            msg = ws.recv(timeout=10)
            p.record("9", "WebSocket message nested 100000 levels deep", None, reply=str(msg)[:200])
        except Exception as e:  # noqa: BLE001
            p.record("9", "WebSocket message nested 100000 levels deep", None, reply=f"closed: {e}")
    # 10. zoom
    r = p.c.post("/render", json={"dataset": "cthead", "view": {"zoom": 1e-170}})
    p.record("10", "view.zoom = 1e-170", r)
    # 5, 6, 12: this host
    h = p.c.get("/health").json()["pool"]
    p.results.append({"item": "5", "tried": "the pool endpoint of this instance (GET /health)",
                      "endpoint": h["endpoint"]})
    mpirun = h["pid"]
    listen = []
    for proto in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/{mpirun}/net/{proto}").read_text().splitlines()[1:]
        except OSError:
            continue
        listen += [ln.split()[1] for ln in lines if ln.split()[3] == "0A"]
    p.results.append({"item": "6", "tried": "TCP listeners in mpirun's network namespace (/proc/MPIRUN/net/tcp*)",
                      "listening": listen, "host_netns_same": os.readlink(f"/proc/{mpirun}/ns/net") ==
                      os.readlink("/proc/self/ns/net")})
    stale = sorted(str(x) for x in Path("/tmp").glob("shearwater-wake-*.sock"))
    p.results.append({"item": "12", "tried": "wake-up socket files in /tmp (every instance on the host)",
                      "found": stale})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", required=True)
    ap.add_argument("--upload-dir", type=Path, default=None, help="the service's upload folder (bytes written)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "reliability" / "probes.json")
    args = ap.parse_args(argv)
    p = Probe(args.url, args.upload_dir)
    run(p)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"url": args.url, "commit": loadtest.git_commit(), "probes": p.results},
                                   indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
