#!/usr/bin/env python3
"""bench_parallel.py: does the rank pool pay? The same orbits at P = 1, 2 and 4 through the real service (issue 8).

Starts one Shearwater service (`python -m app`, the FastAPI server with its supervisor and a
`mpirun -np P swpool` pool) per rank count, all at once, each on its own port and pool endpoint
(ipc:///tmp/sw-bench-par-P.sock; an idle pool costs no CPU), preloads the data sets, and sends the
same request sequences to each P in turn: rows interleaved over P (the order of P alternates from
round to round), so a noise burst on the shared machine hits every P alike. Views go one after
the other over one keep-alive HTTP connection (a bare socket, `--client raw`; or http.client), as POST
/render with format raw (`--format`), ERT 0.95.

Rows (data sets cthead `ct-bone`, engine `engine`, mrbrain `mr-brain`; sizes 256 and 512):
  drag1   90 views 1 degree apart in azimuth (0..89: crosses the principal-axis switch at 45), el 15
  step10  36 views 10 degrees apart (0..350), el 15
  twoaxis 60 views, azimuth += 3 and elevation += 2 (el -30..88: switches about both axes)
  static  one view (az 30, el 15) repeated `--static-frames` times (no repartition)
  tf-edit cthead 256x256: 10 successive inline transfer functions (the ct-bone ramp with its middle
          point moved each time; unique per round, so no classification cache can answer)

Per frame: client wall time, the Server-Timing header (pool stages repartition, render, warp,
composite, encode, total; server queue, pool, server), and when it was sent (`t_mono_us`, CLOCK_MONOTONIC in microseconds:
a `perf sched record -k CLOCK_MONOTONIC -a` beside the run puts each frame on the scheduler's trace; the
worst frames carry it too). The timed rounds read headers only; one
extra round (`--metadata-rounds`, run last) asks `?metadata=true` for repartitioned, bytes_moved and
the per-rank figures, and its wall times against the timed rounds' show what metadata costs.
The first frame of every sequence counts in the whole-sequence fps but not in the "after the first
frame" figures (hitch check). Pool memory: VmRSS / VmHWM of every swpool rank (children of mpirun,
rank from OMPI_COMM_WORLD_RANK) after the preload and at the end.

Writes OUT/parallel.json (everything, machine, git commit, load average), OUT/parallel.md (tables,
issue 8's targets and whether each row meets them) and OUT/parallel.png (frame time per view).

Usage: .venv/bin/python scripts/bench_parallel.py [--ranks 1,2,4] [--rounds 3] [--datasets cthead,engine,mrbrain]
       [--sizes 256,512] [--format raw] [--swpool build/bin/swpool] [--out-dir results/bench] [--quick]
"""
from __future__ import annotations

import argparse
import fnmatch
import http.client
import json
import math
import os
import platform
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from bench_pool import build_info, children, host_ticks, loadavg, mem_status, proc_stat, rank_of, steal_share  # noqa: E402
sys.path.insert(0, str(ROOT / "server"))
from app.names import RESIDENCIES  # noqa: E402

PRESETS = {"cthead": "ct-bone", "engine": "engine", "mrbrain": "mr-brain"}  # data set -> its transfer function
POOL_STAGES = ("start_lag", "classify", "plan", "repartition", "render", "warp", "composite", "encode", "total")
SERVER_STAGES = ("queue", "pool", "server")
START_TIMEOUT_S = 90.0
LOAD_TIMEOUT_S = 180.0
STATIC_VIEW = (30.0, 15.0)
TF_EDITS = 10
NO_PRELOAD = "bench-no-default-preload"  # a default data set that does not exist: memory at start is the empty pool's
# Issue 8's targets (benchmark, not timed tests).
TARGET_RATIO = {256: 1.5, 512: 1.7}       # fps P=2 / P=1 over every orbit row
TARGET_STATIC_512 = 1.7                   # static 512x512 frame, P=2 / P=1
TARGET_HITCH = 2.0                        # 1-degree orbit at P=2: no frame after the first above 2x the median
TARGET_TF_MS = 30.0                       # inline TF edit at 256x256, P=1 median
# The distributed residency's own targets (issue 8, "Distributed memory stays real"): these instead of the
# ones above (which are the replicated residency's); bytes moved per frame are reported, not a number to meet.
TARGET_RATIO_DISTRIBUTED = 1.2            # fps P=2 / P=1 over every orbit row
TARGET_AXIS_SWITCH = 3.0                  # at P=2, a frame that switches principal axis: at most 3x the median


def log(*parts: Any) -> None:
    print(*parts, file=sys.stderr, flush=True)


def pct(xs: list[float], q: float) -> float | None:
    """q-th percentile (0..100), linear between order statistics."""
    xs = sorted(x for x in xs if x is not None)
    if not xs:
        return None
    pos = (len(xs) - 1) * q / 100.0
    lo, hi = math.floor(pos), math.ceil(pos)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def median(xs: list[float]) -> float | None:
    return pct(xs, 50.0)


# ---------------------------------------------------------------- rows: what is sent
@dataclass(frozen=True)
class Row:
    """One request sequence, sent as is to every P."""

    kind: str                    # "orbit" | "static" | "tf-edit"
    name: str                    # drag1, step10, twoaxis, static, tf-edit
    dataset: str
    size: int
    views: tuple[tuple[float, float], ...]  # (azimuth, elevation) per frame

    @property
    def key(self) -> str:
        return f"{self.dataset}/{self.size}/{self.name}"

    def bodies(self, args: argparse.Namespace, round_no: int) -> list[bytes]:
        """The POST /render bodies of this row, encoded before the clock starts."""
        out = []
        for i, (az, el) in enumerate(self.views):
            tf: str | dict = PRESETS[self.dataset]
            if self.kind == "tf-edit":
                tf = edited_tf(i, round_no)
            body = {"dataset": self.dataset, "view": {"azimuth": az, "elevation": el},
                    "width": self.size, "height": self.size, "transfer_function": tf, "method": args.method,
                    "quality": {"ert": args.ert}, "format": args.format}
            out.append(json.dumps(body, separators=(",", ":")).encode())
        return out


def edited_tf(edit: int, round_no: int) -> dict:
    """ct-bone (0.40 -> 0; 0.50 -> 0.6; 0.62 -> 1, ivory, shaded) with its middle point dragged:
    value and alpha move a little per edit, and per round so that a repeat is never a cache hit."""
    v = 0.46 + 0.008 * edit + 0.0007 * round_no
    a = 0.55 + 0.01 * edit
    return {"name": f"bench-edit-{round_no}-{edit}", "domain": "normalized",
            "opacity": [[0.40, 0.0], [round(v, 5), round(a, 4)], [0.62, 1.0]],
            "color": [[0.40, 0.80, 0.70, 0.55], [0.62, 1.00, 0.97, 0.88]],
            "shading": {"enabled": True, "ambient": 0.2, "diffuse": 0.7, "specular": 0.3, "shininess": 20,
                        "lights": [{"direction": [-0.36, 0.48, 0.8], "intensity": 1.0}]}}


def orbit_views(quick: bool) -> dict[str, list[tuple[float, float]]]:
    """Each orbit's (azimuth, elevation) views, in order (pool_ab.py --orbit twoaxis renders the same)."""
    if quick:  # a few views of each kind; drag1 still crosses the switch at 45 degrees
        return {"drag1": [(40.0 + i, 15.0) for i in range(10)], "step10": [(10.0 * i, 15.0) for i in range(5)],
                "twoaxis": [(3.0 * i, -30.0 + 2.0 * i) for i in range(5)]}
    return {"drag1": [(float(i), 15.0) for i in range(90)], "step10": [(10.0 * i, 15.0) for i in range(36)],
            "twoaxis": [(3.0 * i, -30.0 + 2.0 * i) for i in range(60)]}


def make_rows(datasets: list[str], sizes: list[int], quick: bool, static_frames: int) -> list[Row]:
    orbits = orbit_views(quick)
    rows = []
    for ds in datasets:
        for size in sizes:
            for name, views in orbits.items():
                rows.append(Row("orbit", name, ds, size, tuple(views)))
            rows.append(Row("static", "static", ds, size, (STATIC_VIEW,) * static_frames))
    if "cthead" in datasets:
        rows.append(Row("tf-edit", "tf-edit", "cthead", 256, (STATIC_VIEW,) * (3 if quick else TF_EDITS)))
    return rows


# ---------------------------------------------------------------- the service under test
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def is_swpool(pid: int) -> bool:
    st = proc_stat(pid)
    return st is not None and st[2] == "swpool"


class Service:
    """`python -m app` at P ranks: its own port, pool endpoint and upload folder; its own session."""

    def __init__(self, ranks: int, args: argparse.Namespace, work: Path, name: str | None = None,
                 env_extra: dict[str, str] | None = None):
        """`name` tells apart services of the same P (default P<ranks>); `env_extra`: more SHEARWATER_* settings."""
        self.ranks = ranks
        self.port = free_port()
        tag = name or f"P{ranks}"
        self.endpoint = f"ipc:///tmp/sw-bench-par-{name or ranks}.sock"
        self.log_path = work / f"server-{tag}.log"
        self.upload_dir = work / f"uploads-{tag}"
        env = dict(os.environ, PYTHONPATH=str(args.server_dir), SHEARWATER_PORT=str(self.port),
                   SHEARWATER_RANKS=str(ranks), SHEARWATER_POOL_ENDPOINT=self.endpoint,
                   SHEARWATER_DATA_DIRS=json.dumps([str(d) for d in args.data_dirs]),
                   SHEARWATER_UPLOAD_DIR=str(self.upload_dir), SHEARWATER_SWPOOL=str(args.swpool),
                   SHEARWATER_DEFAULT_DATASET=NO_PRELOAD,
                   OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
        if args.log_level:
            env["SHEARWATER_LOG_LEVEL"] = args.log_level
        if args.residency:
            env["SHEARWATER_RESIDENCY"] = args.residency
        if args.memory_limit_mb:
            env["SHEARWATER_MEMORY_LIMIT_MB"] = str(args.memory_limit_mb)
        # Each pool's error-estimate worker calibrates while its own pool is idle, that is while the
        # others are measured: off unless asked for (bench_estimate_frames measures its cost alone).
        env["SHEARWATER_ESTIMATE"] = "true" if args.estimate else "false"
        env.update(env_extra or {})
        self.mpirun_pid: int | None = None
        self.rank_pids: list[int] = []
        with open(self.log_path, "wb") as out:
            self.proc = subprocess.Popen([sys.executable, "-m", "app"], cwd=ROOT, env=env, stdout=out,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)

    def get(self, path: str) -> tuple[int, Any]:
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)
        try:
            conn.request("GET", path)
            r = conn.getresponse()
            return r.status, json.loads(r.read() or b"null")
        finally:
            conn.close()

    def wait_up(self, deadline: float) -> dict:
        last: Any = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"P={self.ranks}: the server exited ({self.proc.returncode}):\n{self.log_tail()}")
            try:
                status, last = self.get("/health")
                if status == 200:
                    self.mpirun_pid = last["pool"]["pid"]
                    self.rank_pids = self._find_ranks()
                    return last
            except (OSError, http.client.HTTPException, ValueError):
                pass
            time.sleep(0.2)
        raise RuntimeError(f"P={self.ranks}: the service did not come up: {last}\n{self.log_tail()}")

    def _find_ranks(self) -> list[int]:
        """swpool children of mpirun, in rank order."""
        deadline = time.monotonic() + 10
        pids: list[int] = []
        while time.monotonic() < deadline and self.mpirun_pid:
            pids = [p for p in children(self.mpirun_pid) if is_swpool(p)]
            if len(pids) == self.ranks:
                break
            time.sleep(0.05)
        return sorted(pids, key=lambda p: (rank_of(p) is None, rank_of(p) or 0, p))

    def load(self, dataset: str) -> dict:
        """POST /datasets/{name}/load and wait for its progress task; the load time as the server saw it."""
        t0 = time.perf_counter()
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        try:
            conn.request("POST", f"/datasets/{dataset}/load")
            r = conn.getresponse()
            reply = json.loads(r.read())
        finally:
            conn.close()
        if r.status != 202:
            raise RuntimeError(f"P={self.ranks}: load {dataset}: {r.status} {reply}")
        deadline = time.monotonic() + LOAD_TIMEOUT_S
        while time.monotonic() < deadline:
            _, task = self.get(f"/progress/{reply['progress_id']}")
            if task["state"] == "done":
                return {"dataset": dataset, "wall_s": time.perf_counter() - t0, "message": task.get("message")}
            if task["state"] == "failed":
                raise RuntimeError(f"P={self.ranks}: load {dataset} failed: {task.get('message')}")
            time.sleep(0.1)
        raise RuntimeError(f"P={self.ranks}: load {dataset} did not finish within {LOAD_TIMEOUT_S:g} s")

    def memory(self) -> list[dict]:
        return [dict(rank=rank_of(p), pid=p, **(mem_status(p) or {})) for p in self.rank_pids]

    def log_tail(self, n: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def stop(self) -> None:
        """SIGTERM to the server's group (it shuts the pool down), then SIGKILL whatever is left:
        the server's group, mpirun's own session (the supervisor starts it with one) and the ranks."""
        for sig, wait_s in ((signal.SIGTERM, 20.0), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is None:
                try:
                    os.killpg(self.proc.pid, sig)
                except OSError:
                    pass
                try:
                    self.proc.wait(wait_s)
                except subprocess.TimeoutExpired:
                    continue
        if self.mpirun_pid and proc_stat(self.mpirun_pid) is not None:
            try:
                os.killpg(self.mpirun_pid, signal.SIGKILL)
            except OSError:
                pass
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(is_swpool(p) for p in self.rank_pids):
            time.sleep(0.1)
        for pid in self.rank_pids:
            if is_swpool(pid):  # the pid still runs swpool: not recycled
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
        Path(self.endpoint.removeprefix("ipc://")).unlink(missing_ok=True)  # harmless when left, but litter


# ---------------------------------------------------------------- the client
def parse_server_timing(value: str | None) -> dict[str, float]:
    """`render;dur=1.2, queue;dur=0.1;desc="..."` -> {"render": 1.2, "queue": 0.1}."""
    out: dict[str, float] = {}
    for part in (value or "").split(","):
        name, _, params = part.strip().partition(";")
        for p in params.split(";"):
            if p.startswith("dur="):
                out[name] = float(p[4:])
    return out


class Client:
    """One keep-alive HTTP/1.1 connection per sequence; a frame is one POST /render (http.client)."""

    def __init__(self, port: int):
        self.port = port
        self.conn: http.client.HTTPConnection | None = None
        self.reconnects = 0
        self.client_cpu_ms: list[float] = []  # per frame: this client's own CPU time (thread time)

    def connect(self) -> None:
        """A fresh connection before a sequence, outside its clock: uvicorn closes a connection idle for 5 s,
        which it is while the other P run the same row."""
        self.close()
        self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=120)
        self.conn.connect()
        self.conn.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _post(self, path: str, body: bytes) -> tuple[http.client.HTTPResponse, bytes]:
        for attempt in (0, 1):
            if self.conn is None:
                self.connect()
            try:
                self.conn.request("POST", path, body, {"Content-Type": "application/json"})
                r = self.conn.getresponse()
                return r, r.read()
            except (http.client.RemoteDisconnected, BrokenPipeError, ConnectionResetError):
                if attempt:
                    raise
                self.reconnects += 1  # the server closed the connection: once more on a new one
                self.connect()
        raise AssertionError("unreachable")

    def _exchange(self, path: str, body: bytes) -> tuple[int, str | None, bytes | memoryview]:
        """One POST: status, its Server-Timing header, the body."""
        r, data = self._post(path, body)
        return r.status, r.getheader("Server-Timing"), data

    def render(self, body: bytes, metadata: bool) -> dict:
        c0 = time.thread_time_ns()
        # When, on the clock `perf sched record -k CLOCK_MONOTONIC` stamps; in us, an int, which the JSON's
        # rounding to 4 significant digits leaves whole.
        sent = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        t0 = time.perf_counter()
        status, server_timing, data = self._exchange("/render?metadata=true" if metadata else "/render", body)
        wall = (time.perf_counter() - t0) * 1e3
        self.client_cpu_ms.append((time.thread_time_ns() - c0) / 1e6)
        if status != 200:
            raise RuntimeError(f"POST /render {status}: {bytes(data[:300])!r}")
        timing = parse_server_timing(server_timing)
        frame: dict[str, Any] = {"t_mono_us": sent, "wall_ms": wall, "pool": {s: timing.get(s) for s in POOL_STAGES},
                                 "server": {s: timing.get(s) for s in SERVER_STAGES},
                                 "client_cpu_ms": self.client_cpu_ms[-1]}
        if metadata:
            meta = json.loads(bytes(data))["metadata"]
            frame["bytes"] = meta.get("width", 0) * meta.get("height", 0)
            frame["repartitioned"] = meta.get("repartitioned")
            frame["bytes_moved"] = meta.get("bytes_moved")
            frame["partition"] = meta.get("partition")
            frame["ranks"] = meta.get("ranks")
        else:
            frame["bytes"] = len(data)
        total = frame["pool"]["total"]
        frame["overhead_ms"] = wall - total if total is not None else None           # client + HTTP + server + zmq
        s, p = frame["server"]["server"], frame["server"]["pool"]
        frame["server_overhead_ms"] = s - p if s is not None and p is not None else None  # the server's own work
        frame["outside_render_ms"] = wall - s if s is not None else None             # client, HTTP, response
        frame["non_pool_ms"] = wall - p if p is not None else None                   # all but the pool round trip
        frame["transport_ms"] = p - total if p is not None and total is not None else None  # zmq + pool loop
        return frame

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


class RawClient(Client):
    """The same keep-alive exchange over a bare socket: the request's bytes built in one piece, the reply read
    with recv_into into one reused buffer up to its Content-Length (what http.client spends on its line reader,
    header parsing and the body's copies is no part of what is measured). Needs a Content-Length reply, which
    POST /render always has."""

    def __init__(self, port: int):
        super().__init__(port)
        self.sock: socket.socket | None = None
        self.buf = bytearray(1 << 20)

    def connect(self) -> None:
        self.close()
        self.sock = socket.create_connection(("127.0.0.1", self.port), timeout=120)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def _read_reply(self) -> tuple[int, str | None, memoryview]:
        view, n, end = memoryview(self.buf), 0, -1
        while end < 0:
            if n == len(self.buf):
                raise RuntimeError("reply headers larger than the client's buffer")
            k = self.sock.recv_into(view[n:])
            if k == 0:
                raise ConnectionResetError("the server closed the connection")
            n += k
            end = self.buf.find(b"\r\n\r\n", max(0, n - k - 3), n)
        lines = bytes(self.buf[:end]).decode("latin-1").split("\r\n")
        status = int(lines[0].split(" ", 2)[1])
        headers = {}
        for line in lines[1:]:
            name, _, value = line.partition(":")
            headers[name.strip().lower()] = value.strip()
        if "content-length" not in headers:
            raise RuntimeError(f"reply without Content-Length: {lines[0]}")
        total = end + 4 + int(headers["content-length"])
        if total > len(self.buf):  # grow once; every later frame of that size reuses it
            grown = bytearray(total)
            grown[:n] = self.buf[:n]
            self.buf = grown
            view = memoryview(self.buf)
        while n < total:
            k = self.sock.recv_into(view[n:total])
            if k == 0:
                raise ConnectionResetError("the server closed the connection mid-reply")
            n += k
        if headers.get("connection", "").lower() == "close":
            self.close()
        return status, headers.get("server-timing"), view[end + 4:total]

    def _exchange(self, path: str, body: bytes) -> tuple[int, str | None, memoryview]:
        request = (f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\nContent-Type: application/json\r\n"
                   f"Content-Length: {len(body)}\r\n\r\n").encode("latin-1") + body
        for attempt in (0, 1):
            if self.sock is None:
                self.connect()
            try:
                self.sock.sendall(request)
                return self._read_reply()
            except (BrokenPipeError, ConnectionResetError):
                if attempt:
                    raise
                self.reconnects += 1  # the server closed the idle connection: once more on a new one
                self.connect()
        raise AssertionError("unreachable")


CLIENTS = {"raw": RawClient, "http.client": Client}


def run_sequence(client: Client, row: Row, bodies: list[bytes], metadata: bool) -> dict:
    client.connect()
    t0 = time.perf_counter()
    frames = []
    for (az, el), body in zip(row.views, bodies):
        f = client.render(body, metadata)
        f["azimuth"], f["elevation"] = az, el
        frames.append(f)
    return {"wall_s": time.perf_counter() - t0, "frames": frames, "loadavg": loadavg()[0]}


# ---------------------------------------------------------------- summaries
def summarize_runs(runs: list[dict]) -> dict:
    """The timed rounds of one row at one P."""
    walls = [f["wall_ms"] for r in runs for f in r["frames"]]
    fps = [len(r["frames"]) / (sum(f["wall_ms"] for f in r["frames"]) / 1e3) for r in runs]
    worst = None
    for k, r in enumerate(runs):
        rest = r["frames"][1:]
        if not rest:
            continue
        med = median([f["wall_ms"] for f in r["frames"]])
        i, f = max(enumerate(rest, start=1), key=lambda t: t[1]["wall_ms"])
        if worst is None or f["wall_ms"] / med > worst["ratio_to_median"]:
            worst = {"round": k, "index": i, "azimuth": f["azimuth"], "elevation": f["elevation"],
                     "wall_ms": f["wall_ms"], "orbit_median_ms": med, "ratio_to_median": f["wall_ms"] / med,
                     "pool": f["pool"], "server": f["server"], "t_mono_us": f.get("t_mono_us")}
    first = [r["frames"][0]["wall_ms"] for r in runs]
    cold = runs[0]["frames"]  # the first pass after the load: where a per-axis build on demand would show
    cold_i = max(range(len(cold)), key=lambda i: cold[i]["wall_ms"])
    cold_med = median([f["wall_ms"] for f in cold])

    def med_of(key: str) -> float | None:
        return median([f[key] for r in runs for f in r["frames"]])

    return {
        "fps": median(fps), "fps_rounds": fps, "frames": len(walls),
        "median_ms": median(walls), "p95_ms": pct(walls, 95), "max_ms": max(walls),
        "first_ms": first, "worst_after_first": worst,
        "first_pass": {"max_ms": cold[cold_i]["wall_ms"], "max_index": cold_i, "median_ms": cold_med,
                       "ratio_to_median": cold[cold_i]["wall_ms"] / cold_med, "pool": cold[cold_i]["pool"],
                       "ratio_to_median_after_first": (max(f["wall_ms"] for f in cold[1:]) / cold_med
                                                       if len(cold) > 1 else 0.0),
                       "first_frame_ms": cold[0]["wall_ms"], "first_frame_pool": cold[0]["pool"]},
        "stage_median_ms": {s: median([f["pool"][s] for r in runs for f in r["frames"]]) for s in POOL_STAGES},
        "server_median_ms": {s: median([f["server"][s] for r in runs for f in r["frames"]]) for s in SERVER_STAGES},
        "overhead_median_ms": med_of("overhead_ms"), "server_overhead_median_ms": med_of("server_overhead_ms"),
        "outside_render_median_ms": med_of("outside_render_ms"), "transport_median_ms": med_of("transport_ms"),
        "non_pool_median_ms": med_of("non_pool_ms"), "client_cpu_median_ms": med_of("client_cpu_ms"),
    }


def summarize_metadata(runs: list[dict], timed_overhead_ms: float | None) -> dict:
    frames = [f for r in runs for f in r["frames"]]
    moved = [f.get("bytes_moved") or 0 for f in frames]
    reps = [f for f in frames if f.get("repartitioned")]
    per_rank: dict[int, dict[str, list]] = {}
    for f in frames:
        ranks = f.get("ranks")
        for k, rk in enumerate(ranks if isinstance(ranks, list) else []):
            slot = per_rank.setdefault(k, {})
            for key, value in rk.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    slot.setdefault(key, []).append(value)
    walls = [f["wall_ms"] for f in frames]
    # Page faults of each frame: its most faulting rank's (ranks[].page_faults, the first touch of new memory).
    faults = [max((rk.get("page_faults") or 0 for rk in f["ranks"]), default=0)
              for f in frames if isinstance(f.get("ranks"), list)]
    return {
        "frames": len(frames), "repartitions": len(reps),
        "page_faults": {"median": median(faults), "max": max(faults, default=0), "sum": sum(faults)} if faults else None,
        "bytes_moved": {"median": median(moved), "max": max(moved, default=0), "sum": sum(moved),
                        "median_when_repartitioned": median([f.get("bytes_moved") or 0 for f in reps])},
        "per_rank_median": {k: {key: median(v) for key, v in d.items()} for k, d in per_rank.items()},
        "median_ms": median(walls),
        # Against the timed rounds' overhead (wall - pool total), not wall time: the pool's own time differs
        # between a first pass and a later one, the cost of metadata does not.
        "metadata_cost_ms": (median([f["overhead_ms"] for f in frames]) - timed_overhead_ms)
        if frames and timed_overhead_ms is not None else None,
        "principal_axes": sorted({str((f.get("partition") or {}).get("principal_axis")) for f in frames}),
    }


# ---------------------------------------------------------------- the run
VECTOR_FLAGS = ("avx2", "fma", "avx512f", "avx512vl", "avx512bw")  # what -march=native builds the hot loops for


def cpu_info() -> dict:
    """The first CPU's model name, family and model, and which of VECTOR_FLAGS it has (/proc/cpuinfo): the same
    model name ("AMD EPYC" in a VM) has come with and without AVX-512 here, and the compositor's paths differ."""
    info: dict = {"cpu": None, "cpu_family": None, "cpu_model": None, "vector_flags": []}
    try:
        for line in open("/proc/cpuinfo"):
            key, _, value = line.partition(":")
            key, value = key.strip(), value.strip()
            if key == "model name":
                info["cpu"] = value
            elif key == "cpu family":
                info["cpu_family"] = int(value)
            elif key == "model":
                info["cpu_model"] = int(value)
            elif key == "flags":
                have = set(value.split())
                info["vector_flags"] = [f for f in VECTOR_FLAGS if f in have]
            elif not line.strip():
                break  # the first CPU only
    except (OSError, ValueError):
        pass
    return info


def cpu_label(m: dict) -> str:
    """'AMD EPYC, family 26 model 2, avx2 fma avx512f ...' from machine_info() (older results: the name alone)."""
    parts = [str(m.get("cpu"))]
    if m.get("cpu_family") is not None:
        parts.append(f"family {m['cpu_family']} model {m.get('cpu_model')}")
    if "vector_flags" in m:
        parts.append(" ".join(m["vector_flags"]) or "no AVX2")
    return ", ".join(parts)


def machine_info() -> dict:
    return {"cores": os.cpu_count(), **cpu_info(), "platform": platform.platform(),
            "python": platform.python_version(), "loadavg_start": loadavg(), "host_ticks_start": host_ticks()}


def git_commit() -> str | None:
    r = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    return r.stdout.strip() or None


def row_selected(row: Row, patterns: list[str] | None) -> bool:
    """--rows: shell patterns over row keys (dataset/size/name, e.g. cthead/512/static or */256/drag1); none: all."""
    return not patterns or any(fnmatch.fnmatchcase(row.key, p) for p in patterns)


def run(args: argparse.Namespace) -> dict:
    rows = [r for r in make_rows(args.datasets, args.sizes, args.quick, args.static_frames) if row_selected(r, args.rows)]
    if not rows:
        raise SystemExit(f"--rows {','.join(args.rows)} selects no row")
    res: dict[str, Any] = {
        "benchmark": "parallel: the same orbits at every P through the service (issue 8)",
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "machine": machine_info(), "git_commit": git_commit(),
        **build_info(str(args.swpool)), "swpool": str(args.swpool),
        "settings": {"ranks": args.ranks, "rounds": args.rounds, "metadata_rounds": args.metadata_rounds,
                     "datasets": {d: PRESETS[d] for d in args.datasets}, "sizes": args.sizes, "format": args.format,
                     "ert": args.ert, "method": args.method, "quick": args.quick, "residency": args.residency,
                     "memory_limit_mb": args.memory_limit_mb, "estimate": args.estimate,
                     "data_dirs": [str(d) for d in args.data_dirs], "server_dir": str(args.server_dir),
                     "static_view": STATIC_VIEW, "rows_filter": args.rows,
                     "client": f"{args.client}, one keep-alive connection, TCP_NODELAY",
                     "order": "per round, each row at every P in turn; P order alternates between rounds; "
                              "metadata rounds (?metadata=true) run last"},
        "targets": {"ratio_p2_p1": TARGET_RATIO, "static_512_ratio": TARGET_STATIC_512,
                    "hitch_ratio_drag1_p2": TARGET_HITCH, "tf_edit_p1_median_ms": TARGET_TF_MS},
        "rows": [{"key": r.key, "kind": r.kind, "name": r.name, "dataset": r.dataset, "size": r.size,
                  "views": list(r.views)} for r in rows],
        "pools": {},
    }
    work = Path(tempfile.mkdtemp(prefix="sw-bench-par-"))
    services: dict[int, Service] = {}
    t_all = time.perf_counter()
    try:
        for P in args.ranks:
            services[P] = Service(P, args, work)
        deadline = time.monotonic() + START_TIMEOUT_S
        for P, svc in services.items():
            health = svc.wait_up(deadline)
            res["pools"][P] = {"ranks": P, "oversubscribed": P > (os.cpu_count() or 1), "port": svc.port,
                               "endpoint": svc.endpoint, "rank_pids": svc.rank_pids, "health": health["pool"],
                               "loads": [], "memory": {"start": svc.memory()}, "runs": {}, "metadata_runs": {}}
        for P, svc in services.items():
            for ds in args.datasets:
                res["pools"][P]["loads"].append(svc.load(ds))
            res["pools"][P]["memory"]["after_load"] = svc.memory()
            log(f"P={P}: up on :{svc.port}, ranks {svc.rank_pids}, loaded {', '.join(args.datasets)}")
        clients = {P: CLIENTS[args.client](svc.port) for P, svc in services.items()}
        passes = [(k, False) for k in range(args.rounds)] + [(args.rounds + k, True) for k in range(args.metadata_rounds)]
        for round_no, metadata in passes:
            order = list(args.ranks) if round_no % 2 == 0 else list(reversed(args.ranks))
            for row in rows:
                bodies = row.bodies(args, round_no)
                for P in order:
                    out = run_sequence(clients[P], row, bodies, metadata)
                    out["round"] = round_no
                    where = res["pools"][P]["metadata_runs" if metadata else "runs"]
                    where.setdefault(row.key, []).append(out)
                fps = {P: len(row.views) / res["pools"][P]["metadata_runs" if metadata else "runs"][row.key][-1]["wall_s"]
                       for P in order}
                log(f"round {round_no}{' (metadata)' if metadata else ''} {row.key:22s} "
                    + "  ".join(f"P={P} {fps[P]:6.1f} fps" for P in args.ranks)
                    + f"  (t={time.perf_counter() - t_all:.0f}s, load {loadavg()[0]:.1f})")
        for c in clients.values():
            c.close()
        for P, svc in services.items():
            res["pools"][P]["memory"]["end"] = svc.memory()
    finally:
        for svc in services.values():
            svc.stop()
        for P, svc in services.items():
            if P in res["pools"]:
                res["pools"][P]["server_log_tail"] = svc.log_tail(10)
        shutil.rmtree(work, ignore_errors=True)
    res["elapsed_s"] = time.perf_counter() - t_all
    res["machine"]["loadavg_end"] = loadavg()
    res["machine"]["steal_share"] = steal_share(res["machine"]["host_ticks_start"], host_ticks())
    summarize(res)
    return res


def summarize(res: dict) -> None:
    """Per row: every P's summary, the ratios to P = 1, the targets."""
    out = []
    for row in res["rows"]:
        key = row["key"]
        per_p = {}
        for P, pool in res["pools"].items():
            if key in pool["runs"]:
                s = summarize_runs(pool["runs"][key])
                if key in pool["metadata_runs"]:
                    s["metadata"] = summarize_metadata(pool["metadata_runs"][key], s["overhead_median_ms"])
                per_p[P] = s
        p1 = per_p.get(1)
        entry = {**row, "per_p": per_p, "ratio": {}}
        for P, s in per_p.items():
            if p1 and P != 1:
                entry["ratio"][P] = s["fps"] / p1["fps"]
            if key in res["pools"][P]["metadata_runs"]:
                s["axis_switches"] = axis_switches(res["pools"][P]["runs"][key], res["pools"][P]["metadata_runs"][key])
        entry["checks"] = checks(entry, distributed=res["settings"].get("residency") == "distributed")
        out.append(entry)
    res["summary"] = out


def axis_switches(runs: list[dict], metadata_runs: list[dict]) -> dict | None:
    """The frames of the timed rounds whose principal axis differs from the frame before's (the axes from the
    metadata round, which renders the same views), against their round's median: the worst of them."""
    axes = [str((f.get("partition") or {}).get("principal_axis")) for f in metadata_runs[0]["frames"]]
    at = [i for i in range(1, len(axes)) if axes[i] != axes[i - 1]]
    worst = None
    for k, r in enumerate(runs):
        med = median([f["wall_ms"] for f in r["frames"]])
        for i in at:
            if i < len(r["frames"]):
                f = r["frames"][i]
                if worst is None or f["wall_ms"] / med > worst["ratio_to_median"]:
                    worst = {"round": k, "index": i, "axes": f"{axes[i - 1]} -> {axes[i]}", "wall_ms": f["wall_ms"],
                             "orbit_median_ms": med, "ratio_to_median": f["wall_ms"] / med, "pool": f["pool"]}
    return {"count": len(at), "worst": worst} if at else None


def checks(entry: dict, distributed: bool = False) -> dict[str, dict]:
    """Issue 8's targets that apply to this row: {name: {target, value, ok}}; `distributed`: the distributed
    residency's targets (fps P = 2 / P = 1 and the axis switch) instead of the replicated ones."""
    r2 = entry["ratio"].get(2)
    p1, p2 = entry["per_p"].get(1), entry["per_p"].get(2)
    c: dict[str, dict] = {}
    if distributed:
        if entry["kind"] == "orbit" and r2 is not None:
            c["fps P2/P1"] = {"target": f">= {TARGET_RATIO_DISTRIBUTED}", "value": r2,
                              "ok": r2 >= TARGET_RATIO_DISTRIBUTED}
        sw = p2 and p2.get("axis_switches")
        if entry["kind"] == "orbit" and sw and sw["worst"]:
            w = sw["worst"]["ratio_to_median"]
            c["axis switch P2"] = {"target": f"<= {TARGET_AXIS_SWITCH}x median", "value": w,
                                   "ok": w <= TARGET_AXIS_SWITCH}
        return c
    if entry["kind"] == "orbit" and r2 is not None:
        c["fps P2/P1"] = {"target": f">= {TARGET_RATIO.get(entry['size'], 1.5)}", "value": r2,
                          "ok": r2 >= TARGET_RATIO.get(entry["size"], 1.5)}
    if entry["kind"] == "orbit" and entry["name"] == "drag1" and p2 and p2["worst_after_first"]:
        w = p2["worst_after_first"]["ratio_to_median"]
        c["hitch P2"] = {"target": f"<= {TARGET_HITCH}x median", "value": w, "ok": w <= TARGET_HITCH}
    if entry["kind"] == "orbit" and entry["name"] == "drag1" and p1:
        # Frame 0 is the transfer function's first frame (its classification and first
        # encoding, reported apart as "first frame"); a per-axis stall shows on the others.
        w = p1["first_pass"]["ratio_to_median_after_first"]
        c["axis stall P1"] = {"target": f"first pass after frame 0: no frame above {TARGET_HITCH}x median",
                              "value": w, "ok": w <= TARGET_HITCH}
    if entry["kind"] == "static" and entry["size"] == 512 and r2 is not None:
        c["static P2/P1"] = {"target": f">= {TARGET_STATIC_512}", "value": r2, "ok": r2 >= TARGET_STATIC_512}
    if entry["kind"] == "tf-edit" and p1:
        c["tf P1 median"] = {"target": f"<= {TARGET_TF_MS} ms", "value": p1["median_ms"],
                             "ok": p1["median_ms"] <= TARGET_TF_MS}
        if p2:
            c["tf P2 faster"] = {"target": "P2 median < P1 median", "value": p2["median_ms"] / p1["median_ms"],
                                 "ok": p2["median_ms"] < p1["median_ms"]}
    return c


# ---------------------------------------------------------------- report
def f1(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def faults_cell(pf: dict | None) -> str:
    """'median (max, sum)' of page_faults from summarize_metadata; '-' for results from before ranks[].page_faults."""
    return f"{pf['median']:.0f} ({pf['max']}, {pf['sum']})" if pf else "-"


def mib(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x / 2**20:.{nd}f}"


def stages(d: dict, keys: tuple[str, ...]) -> str:
    return ", ".join(f"{k} {d[k]:.1f}" for k in keys if d.get(k) is not None)


def write_report(res: dict, out: Path) -> None:
    pools = {int(P): p for P, p in res["pools"].items()}
    ranks = sorted(pools)
    main_p = [P for P in ranks if not pools[P]["oversubscribed"]]
    over_p = [P for P in ranks if pools[P]["oversubscribed"]]
    st = res["settings"]
    m = res["machine"]
    L = ["# Parallel that pays: the same orbits at P = " + ", ".join(map(str, ranks)) + " through the service\n",
         f"`.venv/bin/python scripts/bench_parallel.py{' --quick' if st['quick'] else ''}` (issue 8), "
         f"{res['started']}, commit {str(res.get('git_commit'))[:10]}"
         f"{' (+' + str(res.get('git_dirty_files')) + ' dirty files)' if res.get('git_dirty_files') else ''}, "
         f"swpool `{res['swpool']}` built {res.get('swpool_built')}; {m['cores']} cores ({cpu_label(m)}); "
         f"load average {m['loadavg_start'][0]:.2f} at start, {m['loadavg_end'][0]:.2f} at end"
         + (f", the hypervisor's steal {100 * m['steal_share']:.0f}% of the host's CPU time in the run (/proc/stat)"
            if m.get("steal_share") is not None else "") + "; "
         f"{res['elapsed_s']:.0f} s.\n",
         f"Each P is its own service (`python -m app`, SHEARWATER_RANKS=P) running at the same time; "
         f"POST /render, format {st['format']}, ERT {st['ert']}, method {st['method']}, residency "
         f"{st.get('residency') or 'the server default'}, memory limit "
         f"{str(st['memory_limit_mb']) + ' MiB' if st.get('memory_limit_mb') else 'the pool default'} per rank, "
         "error estimates "
         f"{'on' if st.get('estimate') else 'off (each pool would calibrate while another is measured)'}, "
         f"one keep-alive connection per sequence, "
         f"{st['rounds']} timed rounds ({st['order']}). fps = frames / sum of client wall times over the whole "
         "sequence (first frame and repartitions included; median over rounds). Frame times pool every timed "
         "round. overhead = client wall - pool total (client, HTTP, server, zmq); server = Server-Timing "
         "`server` - `pool` (the server's own work). "
         + (f"**P = {', '.join(map(str, over_p))} oversubscribed** ({m['cores']} cores): in its own table. " if over_p else "")
         + "The machine is shared (load average above): treat figures as indicative.\n"]

    distributed = st.get("residency") == "distributed"
    if distributed:
        L.append("## Targets (issue 8, the distributed residency)\n")
        L.append(f"- fps over the whole orbit, P = 2 / P = 1: >= {TARGET_RATIO_DISTRIBUTED}, every orbit row")
        L.append(f"- an axis switch costs at most {TARGET_AXIS_SWITCH}x the median frame: at P = 2, every frame whose "
                 "principal axis differs from the frame before's (the axes from the metadata round), against its "
                 "round's median, in every timed round")
        L.append("- small view steps move only the lines that enter a module: bytes moved per frame, in the stage "
                 "table (reported, not a number to meet). The replicated residency's hitch, static and "
                 "transfer-function targets do not apply (their figures are in the tables)\n")
    else:
        L.append("## Targets (issue 8)\n")
        L.append(f"- fps over the whole orbit, P = 2 / P = 1: >= {TARGET_RATIO[512]} at 512x512, "
                 f">= {TARGET_RATIO[256]} at 256x256, every orbit row")
        L.append(f"- no hitch: 1-degree orbit at P = 2, no frame after the first above {TARGET_HITCH}x the orbit's "
                 "median")
        L.append(f"- static 512x512 frame: P = 2 / P = 1 >= {TARGET_STATIC_512}")
        L.append(f"- transfer-function edit at 256x256: P = 1 median <= {TARGET_TF_MS} ms, P = 2 faster than P = 1")
        L.append(f"- P = 1 has no first-frame-per-axis stall after a load: in the first pass of the 1-degree orbit, "
                 f"after frame 0 (the transfer function's first frame: classification and first encoding, shown in the "
                 f"first-pass table), no frame above {TARGET_HITCH}x its median (this benchmark's reading of the "
                 "target)\n")
    summary = res["summary"]
    failed = [(e, name, c) for e in summary for name, c in e["checks"].items() if not c["ok"]]
    met = sum(1 for e in summary for c in e["checks"].values() if c["ok"])
    L.append(f"**{met} of {met + len(failed)} checks met.**" + (" Failing:" if failed else ""))
    for e, name, c in failed:
        L.append(f"- {e['key']}: {name} = {c['value']:.2f} (target {c['target']})")
    ratio_rows = [e for e in summary if e["kind"] == "orbit" and 2 in _int_keys(e["ratio"])]

    def ratio_target(e: dict) -> float:
        return TARGET_RATIO_DISTRIBUTED if distributed else TARGET_RATIO.get(e["size"], 1.5)

    if ratio_rows:
        worst = min(ratio_rows, key=lambda e: _int_keys(e["ratio"])[2] / ratio_target(e))
        L.append(f"\nWorst orbit row: **{worst['key']}**, P = 2 / P = 1 = {_int_keys(worst['ratio'])[2]:.2f} "
                 f"(target {ratio_target(worst)}).")
    switch_rows = [(e, e["per_p"][2]["axis_switches"]["worst"]) for e in summary
                   if 2 in e["per_p"] and (e["per_p"][2].get("axis_switches") or {}).get("worst")]
    if switch_rows:
        L.append("\nAxis switches at P = 2 (the worst per row, all timed rounds): "
                 + "; ".join(f"{e['key']} #{w['index']} {w['axes']} {w['wall_ms']:.1f} ms = "
                             f"{w['ratio_to_median']:.1f}x" for e, w in switch_rows) + ".")
    L.append("")

    def table(ps: list[int], title: str) -> None:
        if not ps:
            return
        L.append(f"## {title}\n")
        L.append("| row | " + " | ".join(f"P={P} fps" for P in ps) + " | "
                 + " | ".join(f"P{P}/P1" for P in ps if P != 1) + " | "
                 + " | ".join(f"P={P} med / p95 / max ms" for P in ps) + " | checks |")
        L.append("|---|" + "---|" * (2 * len(ps) + len([P for P in ps if P != 1]) + 1))
        for e in summary:
            pp = _int_keys(e["per_p"])
            rr = _int_keys(e["ratio"])
            cells = [f1(pp[P]["fps"]) if P in pp else "-" for P in ps]
            cells += [f"{rr[P]:.2f}" if P in rr else "-" for P in ps if P != 1]
            cells += [f"{f1(pp[P]['median_ms'])} / {f1(pp[P]['p95_ms'])} / {f1(pp[P]['max_ms'])}" if P in pp else "-"
                      for P in ps]
            ck = "; ".join(f"{n} {c['value']:.2f} {'ok' if c['ok'] else 'FAIL'}" for n, c in e["checks"].items())
            L.append(f"| {e['key']} | " + " | ".join(cells) + f" | {ck or '-'} |")
        L.append("")

    table(sorted(set(main_p) | ({1} & set(ranks))), "fps per row")
    if over_p:
        table(sorted({1} & set(ranks)) + over_p, "Oversubscribed (reported apart)")

    if 2 in ranks:
        L.append("## Worst frame after the first at P = 2 (all timed rounds)\n")
        L.append("| row | frame (az, el) | ms | x median | pool stages ms | server ms |")
        L.append("|---|---|---|---|---|---|")
        for e in summary:
            s = _int_keys(e["per_p"]).get(2)
            w = s and s["worst_after_first"]
            if w:
                L.append(f"| {e['key']} | #{w['index']} ({w['azimuth']:g}, {w['elevation']:g}) | {w['wall_ms']:.1f} | "
                         f"{w['ratio_to_median']:.2f} | {stages(w['pool'], POOL_STAGES)} | {stages(w['server'], SERVER_STAGES)} |")
        L.append("")

    L.append("## First pass after the load (round 0, first frame included): slowest frame, and frame 0\n")
    L.append("Frame 0 is the transfer function's first frame on a freshly loaded data set (classification and the "
             "first encoding); 'after frame 0' is the slowest of the others against the pass's median.\n")
    L.append("| row | " + " | ".join(f"P={P} slowest: ms (x median); after frame 0 (x median)" for P in ranks)
             + " | " + " | ".join(f"P={P} frame 0 ms" for P in ranks) + " | P=1 slowest frame's stages ms |")
    L.append("|---|" + "---|" * (2 * len(ranks) + 1))
    for e in summary:
        if e["kind"] != "orbit":
            continue
        pp = _int_keys(e["per_p"])
        cells = [f"#{pp[P]['first_pass']['max_index']}: {pp[P]['first_pass']['max_ms']:.1f} "
                 f"({pp[P]['first_pass']['ratio_to_median']:.1f}x); "
                 f"{pp[P]['first_pass'].get('ratio_to_median_after_first', 0):.1f}x" if P in pp else "-" for P in ranks]
        first = [f"{pp[P]['first_pass'].get('first_frame_ms', 0):.1f}" if P in pp else "-" for P in ranks]
        L.append(f"| {e['key']} | " + " | ".join(cells) + " | " + " | ".join(first) + " | "
                 + (stages(pp[1]["first_pass"]["pool"], POOL_STAGES) if 1 in pp else "-") + " |")
    L.append("")

    L.append("## Per-request overhead outside the pool (medians, ms)\n")
    L.append("overhead = client wall - pool total; non-pool = client wall - Server-Timing `pool` (client, HTTP and "
             "the whole server); server = `server` - `pool` (the server from the request's arrival in the app to the "
             "reply headers: parsing, validation, checks, metrics); transport = `pool` - pool total (zmq and the "
             "pool's own request handling); client = the benchmark client's own CPU time per request (its thread "
             f"time: building the request, sending, reading the reply; client: {res['settings'].get('client', 'http.client')}).\n")
    L.append("| row | " + " | ".join(f"P={P} overhead / non-pool / server / transport / client" for P in ranks) + " |")
    L.append("|---|" + "---|" * len(ranks))
    for e in summary:
        pp = _int_keys(e["per_p"])
        L.append(f"| {e['key']} | " + " | ".join(
            f"{f1(pp[P]['overhead_median_ms'], 2)} / {f1(pp[P].get('non_pool_median_ms'), 2)} / "
            f"{f1(pp[P]['server_overhead_median_ms'], 2)} / {f1(pp[P]['transport_median_ms'], 2)} / "
            f"{f1(pp[P].get('client_cpu_median_ms'), 2)}" if P in pp else "-"
            for P in ranks) + " |")
    L.append("")

    L.append("## Stage medians (ms) and data moved (metadata round)\n")
    L.append("| row | P | " + " | ".join(s.replace("_", " ") for s in POOL_STAGES) + " | repartitions / frames | "
             "MiB moved median (max, sum) | page faults a frame, its most faulting rank: median (max, sum) | "
             "metadata costs ms |")
    L.append("|---|---|" + "---|" * len(POOL_STAGES) + "---|---|---|---|")
    for e in summary:
        for P, s in sorted(_int_keys(e["per_p"]).items()):
            md = s["stage_median_ms"]
            meta = s.get("metadata")
            L.append(f"| {e['key']} | {P} | " + " | ".join(f1(md[k], 2) for k in POOL_STAGES) + " | "
                     + (f"{meta['repartitions']} / {meta['frames']} | {mib(meta['bytes_moved']['median'], 2)} "
                        f"({mib(meta['bytes_moved']['max'], 2)}, {mib(meta['bytes_moved']['sum'], 2)}) | "
                        f"{faults_cell(meta.get('page_faults'))} | "
                        f"{f1(meta['metadata_cost_ms'], 2)} |" if meta else "- | - | - | - |"))
    L.append("")

    L.append("## Pool memory per rank (MiB, VmRSS / VmHWM)\n")
    L.append("| P | start | after preload | end |")
    L.append("|---|---|---|---|")
    for P in ranks:
        mem = pools[P]["memory"]
        L.append(f"| {P} | " + " | ".join(
            "; ".join(f"r{x.get('rank')}: {mib(x.get('VmRSS'))} / {mib(x.get('VmHWM'))}" for x in mem.get(k, []))
            for k in ("start", "after_load", "end")) + " |")
    L.append("")
    rk = [(e["key"], P, s["metadata"]["per_rank_median"]) for e in summary for P, s in _int_keys(e["per_p"]).items()
          if s.get("metadata") and s["metadata"]["per_rank_median"]]
    if rk:
        L.append("Per-rank reply figures (metadata round, medians over frames), first orbit row per P:\n")
        seen = set()
        for key, P, per in rk:
            if P in seen:
                continue
            seen.add(P)
            L.append(f"- P = {P}, {key}: " + "; ".join(
                f"rank {k}: " + ", ".join(f"{n} {v:.4g}" for n, v in sorted(d.items()) if v is not None)
                for k, d in sorted(per.items(), key=lambda t: int(t[0]))))
        L.append("")
    (out / "parallel.md").write_text("\n".join(L) + "\n")


def _rounded(o: Any) -> Any:
    """Floats to 4 significant digits (times are noisy far above that): the per-frame JSON of a
    full run shrinks by half; the report is written from the rounded figures."""
    if isinstance(o, float):
        return float(f"{o:.4g}")
    if isinstance(o, dict):
        return {k: _rounded(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_rounded(v) for v in o]
    return o


def compact_json(res: dict) -> str:
    return json.dumps(_rounded(res), separators=(",", ":"))


def _int_keys(d: dict) -> dict:
    """JSON turns int keys into strings; the report reads both."""
    return {int(k): v for k, v in d.items()}


def plot(res: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = [e for e in res["summary"] if e["kind"] == "orbit"]
    if not rows:
        return
    ncol = 3
    nrow = math.ceil(len(rows) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 2.9 * nrow), squeeze=False)
    pools = {int(P): p for P, p in res["pools"].items()}
    for ax, e in zip(axes.flat, rows):
        for P in sorted(pools):
            runs = pools[P]["runs"].get(e["key"], [])
            if not runs:
                continue
            n = len(runs[0]["frames"])
            per_view = [median([r["frames"][i]["wall_ms"] for r in runs]) for i in range(n)]
            fps = _int_keys(e["per_p"])[P]["fps"]
            ax.plot(range(n), per_view, lw=1.1, ls="--" if pools[P]["oversubscribed"] else "-",
                    label=f"P={P}{'*' if pools[P]['oversubscribed'] else ''} ({fps:.0f} fps)")
        ax.set_title(e["key"], fontsize=9)
        ax.set_xlabel("view", fontsize=8)
        ax.set_ylabel("ms (median over rounds)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(rows):]:
        ax.axis("off")
    m = res["machine"]
    fig.suptitle(f"POST /render frame time per view ({res['settings']['format']}, ERT {res['settings']['ert']}); "
                 f"* oversubscribed; {m['cores']} cores, load {m['loadavg_start'][0]:.1f}-{m['loadavg_end'][0]:.1f}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------- main
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ranks", default="1,2,4", help="rank counts, comma separated (1 is the reference)")
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds (headers only)")
    ap.add_argument("--metadata-rounds", type=int, default=1, help="extra rounds with ?metadata=true, run last")
    ap.add_argument("--datasets", default="cthead,engine,mrbrain")
    ap.add_argument("--sizes", default="256,512")
    ap.add_argument("--format", default="raw", choices=["raw", "png", "jpeg", "float"])
    ap.add_argument("--method", default="auto")
    ap.add_argument("--ert", type=float, default=0.95)
    ap.add_argument("--static-frames", type=int, default=None, help="frames of the static row (default 20, quick 3)")
    ap.add_argument("--quick", action="store_true", help="a tiny run for tests: cthead, 256, short sequences, 1 round")
    ap.add_argument("--swpool", type=Path, default=Path(os.environ.get("SHEARWATER_SWPOOL") or ROOT / "build/bin/swpool"))
    ap.add_argument("--data-dirs", default=None, help='JSON list or comma list (default: ["data", "../shared/data"])')
    ap.add_argument("--server-dir", type=Path, default=ROOT / "server", help="PYTHONPATH of the server (A/B runs)")
    ap.add_argument("--log-level", default=None, help="SHEARWATER_LOG_LEVEL of the servers (default: theirs)")
    ap.add_argument("--residency", default=None, choices=RESIDENCIES,
                    help="SHEARWATER_RESIDENCY of the pools (default: the server's)")
    ap.add_argument("--memory-limit-mb", type=int, default=None,
                    help="SHEARWATER_MEMORY_LIMIT_MB of the pools, per rank (default: the pool's, 8192)")
    ap.add_argument("--estimate", action="store_true",
                    help="keep the pools' error estimates on (off by default: side-by-side pools disturb each other)")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "results/bench")
    ap.add_argument("--report-only", action="store_true", help="rewrite parallel.md / .png from parallel.json")
    ap.add_argument("--rows", default=None,
                    help="only these rows: comma-separated shell patterns over dataset/size/name "
                         "(e.g. 'cthead/*/static,cthead/*/drag1'); default every row")
    ap.add_argument("--client", default="raw", choices=sorted(CLIENTS),
                    help="the benchmark's HTTP client: raw (a bare keep-alive socket, the leanest) or http.client")
    args = ap.parse_args(argv)
    args.rows = [p.strip() for p in args.rows.split(",") if p.strip()] if args.rows else None
    args.ranks = [int(x) for x in str(args.ranks).split(",")]
    if args.quick:
        args.datasets = "cthead" if args.datasets == ap.get_default("datasets") else args.datasets
        args.sizes = "256" if args.sizes == ap.get_default("sizes") else args.sizes
        args.rounds = 1 if args.rounds == ap.get_default("rounds") else args.rounds
    args.static_frames = args.static_frames or (3 if args.quick else 20)
    args.datasets = [d for d in args.datasets.split(",") if d]
    unknown = [d for d in args.datasets if d not in PRESETS]
    if unknown:
        ap.error(f"unknown data sets {unknown} (known: {', '.join(PRESETS)})")
    args.sizes = [int(x) for x in str(args.sizes).split(",")]
    if args.data_dirs is None:
        dirs = [ROOT / "data", (ROOT / ".." / "shared" / "data").resolve()]
    elif args.data_dirs.lstrip().startswith("["):
        dirs = [Path(d) for d in json.loads(args.data_dirs)]
    else:
        dirs = [Path(d) for d in args.data_dirs.split(",")]
    args.data_dirs = [d.resolve() for d in dirs]  # the server takes relative paths from the repository root
    args.swpool = args.swpool.resolve()
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    jpath = args.out_dir / "parallel.json"
    if args.report_only:
        res = json.loads(jpath.read_text())
    else:
        if not args.swpool.exists():
            log(f"{args.swpool} does not exist (build it: bash scripts/setup.sh, or pass --swpool)")
            return 2
        res = _rounded(run(args))  # the report and the JSON show the same figures
        jpath.write_text(compact_json(res))
    write_report(res, args.out_dir)
    plot(res, args.out_dir / "parallel.png")
    log(f"wrote {jpath}, parallel.md, parallel.png in {args.out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
