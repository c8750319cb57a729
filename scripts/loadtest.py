#!/usr/bin/env python3
"""loadtest.py: the running Shearwater service under many users, timing every frame (issue 9).

Drives the service as its users do, for a bounded time, and stops by itself:
  REST clients       N (--rest), each with its own keep-alive connection, POST /render back to back:
                     an orbit in azimuth, --orbit-step degrees per request, each client from its own
                     starting angle (client i of N starts at i * 360 / N degrees), for --seconds.
  WebSocket clients  M (--ws), each its own /ws connection, dragging: a view update {"type": "view",
                     "moving": true, "client_seq": k, ...} at --ws-hz (the orbit again, from its own
                     angle), for --seconds; then a rest (the same view with "moving": false) and the
                     wait for its still frame (at most --still-timeout seconds more).
A 429/503 with Retry-After is waited out (--retry-after honour) or retried at once (ignore).
The REST connections are opened before the clock starts and speak raw keep-alive HTTP/1.1 over asyncio
streams (--client raw, the default for http://; httpx took about as much CPU per request as the whole
server, on the machine the service shares), on uvloop when installed (--loop).
Requests still in flight at the end are cut (counted apart, not as errors).

Measured, per client and in total (JSON with --json, a table on stdout):
  frames and frames/s; end-to-end latency p50/p95/p99 (REST: request sent to body read; WS: the
  update a frame shows (its client_seq) sent to the frame received); per-stage medians from the
  frames' own timings (REST: the Server-Timing header, pool stages start_lag, classify, plan,
  repartition, render, warp, composite, encode, total and server queue, pool (round trip), server
  (whole request); WS: the frame header's timings_ms and server_ms), plus the server's own overhead
  (server - pool); for WS clients the updates sent, frames received (interactive / still), updates
  coalesced (sent but never shown by a frame), how far behind the latest update sent each frame was
  (in updates and in ms between the two updates' send times), and the time from the rest to the
  still frame; errors by status and code (HTTP status, WS error messages, WS close codes, transport
  failures); the 429/503 refusals (how many, with Retry-After, how long each took); the CPU time of
  the server, of each rank and of the load test itself (also per frame served), and what the host's other
  processes took meanwhile (/proc/stat: on average and every 0.25 s, cpu.series); how the pool served the
  frames (how many came from frame-parallel batches, one rank each: the Server-Timing `batch` entry or the
  WS header's `batch`, by batch size and by rank; the rest all ranks rendered together); the RSS of the server process and of the pool (mpirun and its swpool ranks) before
  and after, when the service is local (the server is the process listening on the URL's port,
  found through /proc/net/tcp* and /proc/*/fd, or --server-pid; the ranks are swpool children of
  the server's mpirun).
--plot draws latency over time, one panel per client kind.

All traffic goes to --url only (default http://127.0.0.1:8000, the local service).

Usage: .venv/bin/python scripts/loadtest.py [--url http://127.0.0.1:8000] [--rest N] [--ws M] [--seconds S]
       [--dataset NAME] [--size WxH] [--format png|jpeg|raw] [--orbit-step DEG] [--ws-hz HZ]
       [--retry-after honour|ignore] [--json OUT.json] [--plot OUT.png] [--client raw|httpx] [--loop uvloop|asyncio]
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import statistics
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import httpx
import websockets

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from bench_parallel import POOL_STAGES, SERVER_STAGES, parse_server_timing  # noqa: E402
from bench_pool import children, host_ticks, mem_status, proc_stat, rank_of  # noqa: E402

PRESETS = {"cthead": "ct-bone", "engine": "engine", "mrbrain": "mr-brain"}  # data set -> its transfer function
STAGES = POOL_STAGES + SERVER_STAGES + ("overhead",)  # overhead = server - pool: the server's own share
ELEVATION = 15.0
REQUEST_TIMEOUT_S = 30.0
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")  # /proc/PID/stat's CPU time unit


# ---------------------------------------------------------------- figures
def pct(xs: list[float], q: float) -> float | None:
    """Percentile q (0..100) by linear interpolation; None for no data."""
    xs = sorted(x for x in xs if x is not None)
    if not xs:
        return None
    k = (len(xs) - 1) * q / 100.0
    lo = int(k)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def dist(xs: list[float]) -> dict[str, Any]:
    xs = [x for x in xs if x is not None]
    return {"n": len(xs), "p50": pct(xs, 50), "p95": pct(xs, 95), "p99": pct(xs, 99),
            "mean": statistics.fmean(xs) if xs else None, "max": max(xs) if xs else None}


def stage_medians(timings: list[dict[str, float]]) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for s in STAGES:
        vals = [t[s] for t in timings if isinstance(t.get(s), (int, float))]
        out[s] = statistics.median(vals) if vals else None
    return out


def batch_of(value: str | None) -> list[int] | None:
    """[frames in its batch, rank that rendered it] from a Server-Timing `batch;desc="2/1"` entry (a frame
    rank-parallel batches rendered, pool/frame_batch.h); None for a frame all ranks rendered together."""
    for part in (value or "").split(","):
        name, _, params = part.strip().partition(";")
        if name == "batch" and params.startswith('desc="'):
            try:
                frames, slot = params[6:].rstrip('"').split("/")
                return [int(frames), int(slot)]
            except ValueError:
                return None
    return None


def batch_summary(frames: list[dict[str, Any]]) -> dict[str, Any]:
    """How the pool served the frames: how many came from frame-parallel batches (one rank each), the batch
    sizes they came in, and how many each rank rendered alone."""
    batched = [f["batch"] for f in frames if f.get("batch")]
    sizes: dict[str, int] = {}
    slots: dict[str, int] = {}
    for n, slot in batched:
        sizes[str(n)] = sizes.get(str(n), 0) + 1
        slots[str(slot)] = slots.get(str(slot), 0) + 1
    return {"frames": len(frames), "batched": len(batched), "together": len(frames) - len(batched),
            "batched_fraction": len(batched) / len(frames) if frames else None,
            "frames_by_batch_size": dict(sorted(sizes.items(), key=lambda kv: int(kv[0]))),
            "frames_by_rank": dict(sorted(slots.items(), key=lambda kv: int(kv[0])))}


def with_overhead(t: dict[str, float]) -> dict[str, float]:
    if isinstance(t.get("server"), (int, float)) and isinstance(t.get("pool"), (int, float)):
        t["overhead"] = t["server"] - t["pool"]
    return t


# ---------------------------------------------------------------- the service's processes (/proc)
def listening_inodes(port: int) -> set[int]:
    """Socket inodes in LISTEN state (0A) on `port`, from /proc/net/tcp and tcp6."""
    out: set[int] = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 9 and f[3] == "0A" and int(f[1].rsplit(":", 1)[1], 16) == port:
                out.add(int(f[9]))
    return out


def pids_with_sockets(inodes: set[int]) -> list[int]:
    want = {f"socket:[{i}]" for i in inodes}
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            for fd in os.listdir(f"/proc/{d}/fd"):
                try:
                    if os.readlink(f"/proc/{d}/fd/{fd}") in want:
                        pids.append(int(d))
                        break
                except OSError:
                    continue
        except OSError:
            continue
    return sorted(pids)


def server_pid_for(url: str) -> int | None:
    port = urlparse(url).port or 80
    pids = pids_with_sockets(listening_inodes(port))
    return pids[0] if pids else None


def is_local(url: str) -> bool:
    host = urlparse(url).hostname or ""
    return host in ("127.0.0.1", "localhost", "::1") or host.startswith("127.")


def comm(pid: int) -> str | None:
    st = proc_stat(pid)
    return st[2] if st else None


def pool_pids(server_pid: int, mpirun_hint: int | None) -> tuple[int | None, list[int]]:
    """(mpirun pid, swpool rank pids in rank order): mpirun is the server's child (the /health pid when it is one)."""
    kids = children(server_pid)
    mpirun = mpirun_hint if mpirun_hint in kids else next(
        (p for p in kids if (comm(p) or "") in ("mpirun", "orterun", "mpiexec", "prterun")), None)
    if mpirun is None:
        return None, []
    ranks = [p for p in children(mpirun) if comm(p) == "swpool"]
    return mpirun, sorted(ranks, key=lambda p: (rank_of(p) is None, rank_of(p) or 0, p))


def host_busy_s() -> float | None:
    """CPU seconds every process on the host has had since boot (all but idle and iowait; steal included)."""
    ticks = host_ticks()
    return None if ticks is None else (sum(ticks) - ticks[3] - ticks[4]) / CLOCK_TICKS


def host_steal_s() -> float | None:
    """CPU seconds the hypervisor gave to other machines while this one wanted them (steal), since boot: on a
    shared virtual machine it is time none of our processes could run, whatever the load average says."""
    ticks = host_ticks()
    return None if ticks is None else ticks[7] / CLOCK_TICKS


def ours_cpu_s(snap: dict | None) -> float | None:
    """CPU seconds so far of the service's processes in `snap` (server, mpirun, ranks), read again now."""
    if not snap:
        return None
    pids = [snap["server"]["pid"], *([snap["mpirun"]["pid"]] if snap.get("mpirun") else []),
            *(r["pid"] for r in snap["ranks"])]
    total = 0.0
    for pid in pids:
        st = proc_stat(pid)
        if st is None:
            return None
        total += st[1] / CLOCK_TICKS
    return total


async def sample_host(snap: dict | None, t0: float, deadline: float, every_s: float = 0.25) -> list[list[float]]:
    """Until the deadline, every `every_s`: [t s (interval's end), host cores busy, the service's, the load test's,
    everything else's] over the interval: whether a dip in frames/s had the cores taken by other work."""
    rows: list[list[float]] = []
    last = (time.perf_counter(), host_busy_s(), ours_cpu_s(snap), time.process_time())
    while (left := deadline - time.perf_counter()) > 0:
        await asyncio.sleep(min(every_s, left))
        now = (time.perf_counter(), host_busy_s(), ours_cpu_s(snap), time.process_time())
        dt = now[0] - last[0]
        if dt > 0 and None not in (now[1], now[2], last[1], last[2]):
            host, ours, me = (now[1] - last[1]) / dt, (now[2] - last[2]) / dt, (now[3] - last[3]) / dt
            rows.append([round(now[0] - t0, 3), round(host, 3), round(ours, 3), round(me, 3),
                         round(max(0.0, host - ours - me), 3)])
        last = now
    return rows


def memory_snapshot(server_pid: int | None, mpirun_hint: int | None) -> dict[str, Any] | None:
    if server_pid is None or proc_stat(server_pid) is None:
        return None
    mpirun, ranks = pool_pids(server_pid, mpirun_hint)

    def one(pid: int) -> dict[str, Any]:
        m = mem_status(pid) or {}
        st = proc_stat(pid)
        return {"pid": pid, "rss_bytes": m.get("VmRSS"), "hwm_bytes": m.get("VmHWM"),
                "cpu_s": st[1] / CLOCK_TICKS if st else None}

    rank_mem = [dict(one(p), rank=rank_of(p)) for p in ranks]
    return {"t": time.time(), "host_busy_s": host_busy_s(), "host_steal_s": host_steal_s(), "server": one(server_pid), "mpirun": one(mpirun) if mpirun else None,
            "ranks": rank_mem, "pool_rss_bytes": sum(r["rss_bytes"] or 0 for r in rank_mem) if ranks else None}


# ---------------------------------------------------------------- the clients
@dataclass
class Stats:
    kind: str                     # "rest" | "ws"
    id: int
    start_azimuth: float
    frames: list[dict[str, Any]] = field(default_factory=list)  # t (s since start), latency_ms, timings, ...
    errors: dict[tuple[str, str], int] = field(default_factory=dict)
    retries: int = 0              # 429/503 answers retried
    cut_at_end: int = 0           # requests in flight at the end (not errors)
    refusals: list[tuple[float, bool]] = field(default_factory=list)  # REST 429/503: (latency ms, had Retry-After)
    # WebSocket only
    updates_sent: int = 0
    drag_s: float | None = None
    rest_to_still_ms: float | None = None
    still_received: bool | None = None
    connected: bool | None = None

    def error(self, status: Any, code: Any) -> None:
        key = (str(status), str(code))
        self.errors[key] = self.errors.get(key, 0) + 1


def render_fields(args: argparse.Namespace, azimuth: float) -> dict[str, Any]:
    body: dict[str, Any] = {"dataset": args.dataset, "width": args.width, "height": args.height,
                            "view": {"azimuth": round(azimuth % 360.0, 3), "elevation": args.elevation}}
    if args.transfer_function:
        body["transfer_function"] = args.transfer_function
    return body


def error_code(r: Any) -> str:
    try:
        return str(r.json()["error"]["code"])
    except Exception:  # noqa: BLE001 - not the service's error body
        return "-"


class Reply:
    """What a REST client needs of a response: status, headers (lower-case names), body."""

    def __init__(self, status_code: int, headers: dict[str, str], content: bytes):
        self.status_code = status_code
        self.headers = headers
        self.content = content

    def json(self) -> Any:
        return json.loads(self.content)


class RawHttpClient:
    """One keep-alive HTTP/1.1 connection over asyncio streams (plain http:// only): POST with a
    Content-Length body, the response read by its Content-Length (or chunks). The load generator shares
    the machine with the service, and httpx costs it about as much CPU per request as the whole server
    (measured: 2-6 ms per frame); this client a small fraction of that (`--client httpx` keeps httpx)."""

    class Error(Exception):
        pass

    def __init__(self, url: str, headers: dict[str, str]):
        u = urlparse(url)
        if u.scheme != "http":
            raise ValueError("the raw client speaks plain http:// only (use --client httpx)")
        self.host, self.port = u.hostname or "127.0.0.1", u.port or 80
        self.prefix = u.path.rstrip("/")
        extra = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
        self.head = f"Host: {u.netloc}\r\nContent-Type: application/json\r\n{extra}"
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def connect(self) -> None:
        self.reader, self.writer = await asyncio.open_connection(self.host, self.port)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        self.reader = self.writer = None

    async def post(self, path: str, body: bytes) -> Reply:
        try:
            if self.writer is None:
                await self.connect()
            assert self.reader is not None and self.writer is not None
            self.writer.write(f"POST {self.prefix}{path} HTTP/1.1\r\n{self.head}Content-Length: {len(body)}\r\n\r\n"
                              .encode() + body)
            head = await self.reader.readuntil(b"\r\n\r\n")
            lines = head.decode("latin-1").split("\r\n")
            status = int(lines[0].split(" ", 2)[1])
            headers: dict[str, str] = {}
            for line in lines[1:]:
                if line:
                    k, _, v = line.partition(":")
                    headers[k.strip().lower()] = v.strip()
            if "content-length" in headers:
                content = await self.reader.readexactly(int(headers["content-length"]))
            elif headers.get("transfer-encoding", "").lower() == "chunked":
                parts = []
                while True:
                    size = int((await self.reader.readuntil(b"\r\n")).split(b";")[0], 16)
                    parts.append(await self.reader.readexactly(size + 2))
                    if size == 0:
                        break
                content = b"".join(p[:-2] for p in parts)
            else:
                content = await self.reader.read()
                headers["connection"] = "close"
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError, IndexError) as e:
            self.close()
            raise RawHttpClient.Error(type(e).__name__) from e
        if headers.get("connection", "").lower() == "close":
            self.close()
        return Reply(status, headers, content)


async def rest_client(st: Stats, args: argparse.Namespace, t0: float, deadline: float, conn: Any = None) -> None:
    """Orbits until the deadline: POST /render back to back over one keep-alive connection (`conn`: a
    RawHttpClient made and connected before the clock started; None: an httpx client of its own)."""
    own = None
    if conn is None:
        limits = httpx.Limits(max_connections=1, max_keepalive_connections=1)
        own = httpx.AsyncClient(base_url=args.url, timeout=REQUEST_TIMEOUT_S, limits=limits, headers=args.headers)
    try:
        k = 0
        while (left := deadline - time.perf_counter()) > 0:
            body = render_fields(args, st.start_azimuth + k * args.orbit_step)
            body["format"] = args.format
            ts = time.perf_counter()
            try:
                if own is not None:
                    r = await asyncio.wait_for(own.post("/render", json=body), left)
                else:
                    r = await asyncio.wait_for(conn.post("/render", json.dumps(body).encode()), left)
            except asyncio.TimeoutError:
                st.cut_at_end += 1
                return
            except (httpx.HTTPError, RawHttpClient.Error) as e:
                st.error("transport", str(e) if isinstance(e, RawHttpClient.Error) else type(e).__name__)
                await asyncio.sleep(min(0.05, max(0.0, deadline - time.perf_counter())))
                continue
            te = time.perf_counter()
            if r.status_code == 200:
                timing = r.headers.get("server-timing")
                st.frames.append({"t": te - t0, "latency_ms": (te - ts) * 1000.0, "bytes": len(r.content),
                                  "timings": with_overhead(parse_server_timing(timing)), "batch": batch_of(timing)})
                k += 1
                continue
            st.error(r.status_code, error_code(r))
            if r.status_code in (429, 503):
                st.retries += 1
                st.refusals.append(((te - ts) * 1000.0, "retry-after" in r.headers))
                if args.retry_after == "honour":
                    try:
                        wait = float(r.headers.get("retry-after", "1"))
                    except ValueError:
                        wait = 1.0
                    await asyncio.sleep(max(0.0, min(wait, deadline - time.perf_counter())))
            else:
                k += 1  # a lasting error: move on (and do not spin at full speed)
                await asyncio.sleep(min(0.01, max(0.0, deadline - time.perf_counter())))
    finally:
        if own is not None:
            await own.aclose()
        elif conn is not None:
            conn.close()


def ws_url(url: str) -> str:
    u = urlparse(url)
    scheme = "wss" if u.scheme == "https" else "ws"
    return f"{scheme}://{u.netloc}{u.path.rstrip('/')}/ws"


async def ws_client(st: Stats, args: argparse.Namespace, t0: float, drag_end: float) -> None:
    sent: dict[int, float] = {}          # client_seq -> perf_counter when sent
    latest = [-1]                        # newest client_seq sent
    rest_seq: list[int | None] = [None]
    rest_at = [0.0]
    still = asyncio.Event()
    try:
        ws = await asyncio.wait_for(websockets.connect(ws_url(args.url), max_size=None, open_timeout=10,
                                                       ping_interval=None, additional_headers=args.headers), 15)
    except websockets.InvalidStatus as e:
        st.connected = False
        st.error(f"ws_handshake_{e.response.status_code}", "-")
        return
    except (OSError, asyncio.TimeoutError, websockets.WebSocketException) as e:
        st.connected = False
        st.error("transport", type(e).__name__)
        return
    st.connected = True

    async def receiver() -> None:
        try:
            async for msg in ws:
                tr = time.perf_counter()
                if isinstance(msg, str):
                    body = json.loads(msg)
                    if body.get("type") == "error":
                        st.error(body.get("status"), (body.get("error") or {}).get("code"))
                        if body.get("status") in (429, 503):
                            st.retries += 1
                    continue
                n = struct.unpack(">I", msg[:4])[0]
                h = json.loads(msg[4:4 + n])
                cs = h.get("client_seq")
                timings = dict(h.get("timings_ms") or {})
                timings.update(h.get("server_ms") or {})
                f = {"t": tr - t0, "quality": h.get("quality"), "client_seq": cs, "bytes": len(msg) - 4 - n,
                     "timings": with_overhead({k: v for k, v in timings.items() if isinstance(v, (int, float))}),
                     "server_latency_ms": h.get("latency_ms"), "during_drag": rest_seq[0] is None}
                b = h.get("batch")
                if isinstance(b, dict) and isinstance(b.get("frames"), int) and isinstance(b.get("slot"), int):
                    f["batch"] = [b["frames"], b["slot"]]
                if isinstance(cs, int) and cs in sent:
                    f["latency_ms"] = (tr - sent[cs]) * 1000.0
                    f["behind_updates"] = latest[0] - cs
                    f["behind_ms"] = (sent[latest[0]] - sent[cs]) * 1000.0
                st.frames.append(f)
                if rest_seq[0] is not None and cs == rest_seq[0] and h.get("quality") == "still" and not still.is_set():
                    st.rest_to_still_ms = (tr - rest_at[0]) * 1000.0
                    still.set()
        except websockets.ConnectionClosed as e:
            if e.rcvd is not None and e.rcvd.code not in (1000, 1001):
                st.error(f"ws_close_{e.rcvd.code}", e.rcvd.reason or "-")

    rx = asyncio.create_task(receiver())
    try:
        period = 1.0 / args.ws_hz
        k = 0
        start = time.perf_counter()
        next_at = start
        while (now := time.perf_counter()) < drag_end and not rx.done():
            update = {"type": "view", "moving": True, "client_seq": k, "format": args.ws_format,
                      **render_fields(args, st.start_azimuth + k * args.orbit_step)}
            sent[k] = time.perf_counter()
            latest[0] = k
            await ws.send(json.dumps(update))
            st.updates_sent += 1
            k += 1
            next_at = max(next_at + period, time.perf_counter() - period)  # no burst to catch up after a stall
            await asyncio.sleep(max(0.0, min(next_at, drag_end) - time.perf_counter()))
        st.drag_s = time.perf_counter() - start
        if not rx.done():   # the rest: where the drag stopped, not moving
            update = {"type": "view", "moving": False, "client_seq": k, "format": args.ws_format,
                      **render_fields(args, st.start_azimuth + max(0, k - 1) * args.orbit_step)}
            rest_seq[0] = k
            sent[k] = rest_at[0] = time.perf_counter()
            latest[0] = k
            await ws.send(json.dumps(update))
            try:
                await asyncio.wait_for(still.wait(), args.still_timeout)
            except asyncio.TimeoutError:
                pass
        st.still_received = still.is_set()
    except websockets.ConnectionClosed:
        st.still_received = still.is_set()
    finally:
        try:
            await asyncio.wait_for(ws.close(), 5)
        except (asyncio.TimeoutError, websockets.WebSocketException, OSError):
            pass
        rx.cancel()
        try:
            await rx
        except (asyncio.CancelledError, Exception):  # noqa: BLE001 - closing anyway
            pass


# ---------------------------------------------------------------- the run
async def health(url: str) -> dict[str, Any] | None:
    try:
        async with httpx.AsyncClient(base_url=url, timeout=10) as c:
            r = await c.get("/health")
            return r.json()
    except (httpx.HTTPError, ValueError):
        return None


async def warm_up(args: argparse.Namespace) -> None:
    """One render, so the data set is loaded and classified before the clock starts."""
    async with httpx.AsyncClient(base_url=args.url, timeout=180, headers=args.headers) as c:
        body = dict(render_fields(args, 0.0), format=args.format)
        for _ in range(3):
            r = await c.post("/render", json=body)
            if r.status_code == 200:
                return
            await asyncio.sleep(1.0)
        raise SystemExit(f"warm-up render failed: {r.status_code} {r.text[:300]}")


async def run_load(args: argparse.Namespace) -> dict[str, Any]:
    h0 = await health(args.url)
    if h0 is None:
        raise SystemExit(f"no service at {args.url} (GET /health failed)")
    local = is_local(args.url)
    server_pid = args.server_pid or (server_pid_for(args.url) if local else None)
    mpirun_hint = ((h0 or {}).get("pool") or {}).get("pid")
    if not args.no_warm_up:
        await warm_up(args)
    mem_before = memory_snapshot(server_pid, mpirun_hint)
    load_before = os.getloadavg()

    rest = [Stats("rest", i, (i * 360.0 / args.rest) if args.rest else 0.0) for i in range(args.rest)]
    wss = [Stats("ws", i, (i * 360.0 / args.ws + 180.0 / max(1, args.ws)) if args.ws else 0.0) for i in range(args.ws)]
    # The REST connections are opened before the clock starts (64 httpx clients took seconds of CPU to make).
    conns: list[Any] = [None] * len(rest)
    if args.client == "raw":
        conns = [RawHttpClient(args.url, args.headers) for _ in rest]
        await asyncio.gather(*(c.connect() for c in conns))
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    deadline = t0 + args.seconds
    tasks = ([rest_client(s, args, t0, deadline, c) for s, c in zip(rest, conns)]
             + [ws_client(s, args, t0, deadline) for s in wss])
    sampler = asyncio.ensure_future(sample_host(mem_before, t0, deadline)) if mem_before else None
    await asyncio.gather(*tasks)
    host_series = await sampler if sampler else []
    wall_s = time.perf_counter() - t0
    client_cpu_s = time.process_time() - cpu0

    h1 = await health(args.url)
    mem_after = memory_snapshot(server_pid, ((h1 or {}).get("pool") or {}).get("pid") or mpirun_hint)
    res = summarize(args, rest, wss, wall_s, h0, h1, mem_before, mem_after, server_pid, load_before)
    # the load generator shares the machine with the service: what it took itself
    res["machine"]["loadtest_cpu_s"] = client_cpu_s
    res["machine"]["loadtest_cpu_fraction"] = client_cpu_s / wall_s if wall_s else None
    res["cpu"] = cpu_use(mem_before, mem_after, client_cpu_s, wall_s, res["total"]["frames"])
    res["cpu"]["series"] = host_series
    others = [r[4] for r in host_series]
    res["cpu"]["others_cores_max"] = max(others) if others else None  # the busiest 0.25 s of other work
    return res


def cpu_use(before: dict | None, after: dict | None, client_cpu_s: float, wall_s: float, frames: int) -> dict[str, Any]:
    """Where the machine's CPU went during the run: the server process, each rank, the load test itself
    (seconds, fraction of one core, and milliseconds per frame served)."""
    def delta(b: dict | None, a: dict | None) -> float | None:
        if not b or not a or b.get("cpu_s") is None or a.get("cpu_s") is None or b["pid"] != a["pid"]:
            return None
        return a["cpu_s"] - b["cpu_s"]

    out: dict[str, Any] = {"wall_s": wall_s, "loadtest_s": client_cpu_s, "server_s": None, "ranks_s": None}
    if before and after:
        out["server_s"] = delta(before["server"], after["server"])
        ranks_b = {r["pid"]: r for r in before["ranks"]}
        out["ranks_s"] = [delta(ranks_b.get(r["pid"]), r) for r in after["ranks"]]
    parts = [out["server_s"], client_cpu_s, *(out["ranks_s"] or [])]
    known = [x for x in parts if x is not None]
    out["total_s"] = sum(known) if known else None
    out["cores_busy"] = out["total_s"] / wall_s if known and wall_s else None
    # The host's other work in the same time (other processes; mpirun is the service's): cores the run did not get.
    out["host_busy_s"] = out["others_s"] = out["others_cores"] = None
    if before and after and before.get("host_busy_s") is not None and after.get("host_busy_s") is not None:
        out["host_busy_s"] = after["host_busy_s"] - before["host_busy_s"]
        mpirun_s = delta(before.get("mpirun"), after.get("mpirun")) if before.get("mpirun") and after.get("mpirun") else 0.0
        if out["total_s"] is not None:
            out["others_s"] = max(0.0, out["host_busy_s"] - out["total_s"] - (mpirun_s or 0.0))
            out["others_cores"] = out["others_s"] / wall_s if wall_s else None
    out["steal_s"] = out["steal_cores"] = None  # of others_s, the hypervisor's (the host's other machines)
    if before and after and before.get("host_steal_s") is not None and after.get("host_steal_s") is not None:
        out["steal_s"] = after["host_steal_s"] - before["host_steal_s"]
        out["steal_cores"] = out["steal_s"] / wall_s if wall_s else None
    per = lambda x: None if x is None or not frames else 1000.0 * x / frames  # noqa: E731
    out["ms_per_frame"] = {"server": per(out["server_s"]), "loadtest": per(client_cpu_s),
                           "ranks": per(sum(x for x in (out["ranks_s"] or []) if x is not None) if out["ranks_s"] else None),
                           "by_rank": [per(x) for x in (out["ranks_s"] or [])]}
    return out


def client_summary(st: Stats, seconds: float) -> dict[str, Any]:
    lat = [f.get("latency_ms") for f in st.frames]
    d: dict[str, Any] = {
        "kind": st.kind, "id": st.id, "start_azimuth": round(st.start_azimuth, 3),
        "frames": len(st.frames), "fps": len(st.frames) / seconds, "latency_ms": dist(lat),
        "stages_ms": stage_medians([f["timings"] for f in st.frames]),
        "errors": sum(st.errors.values()), "retries": st.retries, "cut_at_end": st.cut_at_end,
    }
    if st.kind == "ws":
        drag = [f for f in st.frames if f["during_drag"]]
        shown = {f["client_seq"] for f in st.frames if isinstance(f.get("client_seq"), int)}
        drag_updates = st.updates_sent
        d.update({
            "connected": st.connected, "updates_sent": drag_updates,
            "frames_received": len(st.frames),
            "frames_interactive": sum(1 for f in st.frames if f["quality"] == "interactive"),
            "frames_still": sum(1 for f in st.frames if f["quality"] == "still"),
            "frames_coalesced": max(0, drag_updates - len({s for s in shown if s < drag_updates})),
            "drag_s": st.drag_s,
            "drag_fps": (len(drag) / st.drag_s) if st.drag_s else 0.0,
            "behind_updates": dist([f.get("behind_updates") for f in drag]),
            "behind_ms": dist([f.get("behind_ms") for f in drag]),
            "rest_to_still_ms": st.rest_to_still_ms, "still_received": st.still_received,
        })
    return d


def summarize(args, rest, wss, wall_s, h0, h1, mem_before, mem_after, server_pid, load_before) -> dict[str, Any]:
    seconds = args.seconds
    clients = [client_summary(s, seconds) for s in rest + wss]
    every = rest + wss
    errors: dict[tuple[str, str], int] = {}
    for s in every:
        for k, v in s.errors.items():
            errors[k] = errors.get(k, 0) + v

    def kind_block(stats: list[Stats]) -> dict[str, Any]:
        frames = [f for s in stats for f in s.frames]
        fps = [len(s.frames) / seconds for s in stats]
        return {"clients": len(stats), "frames": len(frames), "fps": len(frames) / seconds,
                "fps_per_client": {"min": min(fps) if fps else None, "median": statistics.median(fps) if fps else None,
                                   "max": max(fps) if fps else None},
                "latency_ms": dist([f.get("latency_ms") for f in frames]),
                "stages_ms": stage_medians([f["timings"] for f in frames]), "batches": batch_summary(frames)}

    ws_block: dict[str, Any] | None = None
    if wss:
        ws_clients = [c for c in clients if c["kind"] == "ws"]
        drag_frames = [f for s in wss for f in s.frames if f["during_drag"]]
        rts = [c["rest_to_still_ms"] for c in ws_clients]
        ws_block = {
            "updates_sent": sum(c["updates_sent"] for c in ws_clients),
            "frames_received": sum(c["frames_received"] for c in ws_clients),
            "frames_interactive": sum(c["frames_interactive"] for c in ws_clients),
            "frames_still": sum(c["frames_still"] for c in ws_clients),
            "frames_coalesced": sum(c["frames_coalesced"] for c in ws_clients),
            "frames_per_client": {"min": min(c["frames_received"] for c in ws_clients),
                                  "median": statistics.median(c["frames_received"] for c in ws_clients),
                                  "max": max(c["frames_received"] for c in ws_clients)},
            "behind_updates": dist([f.get("behind_updates") for f in drag_frames]),
            "behind_ms": dist([f.get("behind_ms") for f in drag_frames]),
            "rest_to_still_ms": dist(rts),
            "still_missing": sum(1 for c in ws_clients if not c["still_received"]),
            "stages_ms_interactive": stage_medians([f["timings"] for s in wss for f in s.frames
                                                    if f["quality"] == "interactive"]),
            "stages_ms_still": stage_medians([f["timings"] for s in wss for f in s.frames if f["quality"] == "still"]),
        }
    all_frames = [f for s in every for f in s.frames]
    res = {
        "tool": "scripts/loadtest.py", "argv": args.argv,
        "args": {k: v for k, v in vars(args).items()},
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "git_commit": git_commit(),
        "machine": {"host": platform.node(), "cpus": os.cpu_count(), "loadavg_before": list(load_before),
                    "loadavg_after": list(os.getloadavg())},
        "service": {"url": args.url, "server_pid": server_pid,
                    "pool_before": (h0 or {}).get("pool"), "pool_after": (h1 or {}).get("pool")},
        "seconds": seconds, "wall_s": wall_s,
        "total": {"clients": len(every), "frames": len(all_frames), "fps": len(all_frames) / seconds,
                  "latency_ms": dist([f.get("latency_ms") for f in all_frames])},
        "rest": kind_block(rest) if rest else None,
        "ws": dict(kind_block(wss), **ws_block) if wss else None,
        "clients": clients,
        "refusals": refusal_summary([x for s in rest for x in s.refusals]),
        "errors": {"total": sum(errors.values()),
                   "by_status_code": [{"status": k[0], "code": k[1], "count": v} for k, v in sorted(errors.items())],
                   "retries": sum(s.retries for s in every), "cut_at_end": sum(s.cut_at_end for s in every)},
        "memory": {"before": mem_before, "after": mem_after,
                   "note": None if mem_before else "not measured: the service is not local or its process was not found"},
        # [kind, client, t s, latency ms, quality] per frame, for the plot
        "series": [[s.kind, s.id, round(f["t"], 4), round(f["latency_ms"], 3) if f.get("latency_ms") is not None else None,
                    f.get("quality", "rest")] for s in every for f in s.frames],
    }
    return res


def refusal_summary(refusals: list[tuple[float, bool]]) -> dict[str, Any]:
    """REST 429/503 answers: how many, how many said Retry-After, how long each took to arrive."""
    return {"count": len(refusals), "with_retry_after": sum(1 for _, ra in refusals if ra),
            "latency_ms": dist([ms for ms, _ in refusals])}


def git_commit() -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        return r.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


# ---------------------------------------------------------------- output
def f1(x: Any, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def mib(b: Any) -> str:
    return "-" if b is None else f"{b / 2**20:.1f}"


def print_table(res: dict[str, Any], out=sys.stdout) -> None:
    a = res["args"]
    p = lambda *s: print(*s, file=out)  # noqa: E731
    p(f"loadtest: {a['rest']} REST + {a['ws']} WS clients, {res['seconds']:g} s, {a['dataset']} "
      f"{a['width']}x{a['height']} {a['format']}, orbit step {a['orbit_step']:g} deg, ws {a['ws_hz']:g} Hz, "
      f"retry-after {a['retry_after']}, {res['service']['url']}")
    p(f"{'client':>8} {'frames':>6} {'fps':>7} {'p50 ms':>8} {'p95 ms':>8} {'p99 ms':>8} {'errors':>6}  ws: "
      f"{'updates':>7} {'coalesced':>9} {'behind p95':>10} {'behind ms p95':>13} {'rest->still ms':>14}")
    for c in res["clients"]:
        lat = c["latency_ms"]
        ws = ""
        if c["kind"] == "ws":
            ws = (f"{c['updates_sent']:>7} {c['frames_coalesced']:>9} {f1(c['behind_updates']['p95']):>10} "
                  f"{f1(c['behind_ms']['p95']):>13} {f1(c['rest_to_still_ms']):>14}")
        p(f"{c['kind'] + str(c['id']):>8} {c['frames']:>6} {c['fps']:>7.1f} {f1(lat['p50']):>8} {f1(lat['p95']):>8} "
          f"{f1(lat['p99']):>8} {c['errors']:>6}      {ws}")
    t = res["total"]
    p(f"{'total':>8} {t['frames']:>6} {t['fps']:>7.1f} {f1(t['latency_ms']['p50']):>8} {f1(t['latency_ms']['p95']):>8} "
      f"{f1(t['latency_ms']['p99']):>8} {res['errors']['total']:>6}")
    for kind in ("rest", "ws"):
        b = res.get(kind)
        if not b:
            continue
        st = b["stages_ms"]
        p(f"{kind} stage medians (ms): " + ", ".join(f"{s} {f1(st[s], 2)}" for s in STAGES if st.get(s) is not None))
    if res.get("ws"):
        w = res["ws"]
        p(f"ws: {w['updates_sent']} updates, {w['frames_received']} frames ({w['frames_interactive']} interactive, "
          f"{w['frames_still']} still), {w['frames_coalesced']} coalesced; frames per client min/median/max "
          f"{w['frames_per_client']['min']}/{f1(w['frames_per_client']['median'])}/{w['frames_per_client']['max']}; "
          f"behind p50/p95 {f1(w['behind_updates']['p50'])}/{f1(w['behind_updates']['p95'])} updates, "
          f"{f1(w['behind_ms']['p50'])}/{f1(w['behind_ms']['p95'])} ms; rest->still p50/max "
          f"{f1(w['rest_to_still_ms']['p50'])}/{f1(w['rest_to_still_ms']['max'])} ms, {w['still_missing']} missing")
    bt = (res.get("rest") or {}).get("batches") or {}
    if bt.get("frames"):
        p(f"rest frames from frame-parallel batches: {bt['batched']} of {bt['frames']} "
          f"({100 * bt['batched_fraction']:.0f}%; by batch size "
          f"{', '.join(f'{k}: {v}' for k, v in bt['frames_by_batch_size'].items()) or '-'}; by rank "
          f"{', '.join(f'{k}: {v}' for k, v in bt['frames_by_rank'].items()) or '-'}), {bt['together']} by all ranks together")
    rf = res.get("refusals") or {}
    if rf.get("count"):
        p(f"refusals: {rf['count']} (429/503), {rf['with_retry_after']} with Retry-After, answered after p50/p95 "
          f"{f1(rf['latency_ms']['p50'])}/{f1(rf['latency_ms']['p95'])} ms")
    e = res["errors"]
    p("errors: " + (", ".join(f"{x['status']} {x['code']} x{x['count']}" for x in e["by_status_code"]) or "none")
      + f" (retries {e['retries']}, cut at end {e['cut_at_end']})")
    mc = res["machine"]
    if mc.get("loadtest_cpu_s") is not None:
        p(f"the load test itself: {mc['loadtest_cpu_s']:.1f} s CPU ({100 * mc['loadtest_cpu_fraction']:.0f}% of a core); "
          f"load average {mc['loadavg_before'][0]:.2f} -> {mc['loadavg_after'][0]:.2f}")
    c = res.get("cpu") or {}
    if c.get("server_s") is not None:
        pf = c["ms_per_frame"]
        p(f"CPU: server {c['server_s']:.1f} s, ranks {', '.join(f1(x) for x in c['ranks_s'])} s, load test "
          f"{c['loadtest_s']:.1f} s ({f1(c['cores_busy'], 2)} cores busy); per frame served: server {f1(pf['server'], 2)} ms, "
          f"ranks {f1(pf['ranks'], 2)} ms ({', '.join(f1(x, 2) for x in pf.get('by_rank') or [])}), "
          f"load test {f1(pf['loadtest'], 2)} ms")
        if c.get("others_cores") is not None:
            p(f"other work on the host meanwhile: {f1(c['others_cores'], 2)} cores on average, "
              f"{f1(c.get('others_cores_max'), 2)} in its busiest 0.25 s (cpu.series has each 0.25 s)"
              + (f", of which the hypervisor's steal {f1(c['steal_cores'], 2)} cores" if c.get("steal_cores") is not None else ""))
    m = res["memory"]
    if m["before"] and m["after"]:
        b, af = m["before"], m["after"]
        p(f"memory RSS MiB: server {mib(b['server']['rss_bytes'])} -> {mib(af['server']['rss_bytes'])}, "
          f"pool ({len(af['ranks'])} ranks) {mib(b['pool_rss_bytes'])} -> {mib(af['pool_rss_bytes'])}")
    else:
        p(f"memory: {m['note']}")


def draw(ax_by_kind: dict[str, Any], res: dict[str, Any], title: str | None = None) -> None:
    """Latency over time, one axes per client kind present; a line per client (REST) or per client and quality (WS)."""
    import matplotlib
    import matplotlib.ticker
    by: dict[tuple[str, int], list[tuple[float, float, str]]] = {}
    for kind, cid, t, lat, q in res["series"]:
        if lat is not None:
            by.setdefault((kind, cid), []).append((t, lat, q))
    for kind, ax in ax_by_kind.items():
        keys = sorted(k for k in by if k[0] == kind)
        cmap = (matplotlib.colormaps["tab10"] if len(keys) <= 10 else matplotlib.colormaps["viridis"].resampled(len(keys)))
        for i, key in enumerate(keys):
            pts = by[key]
            inter = [(t, l) for t, l, q in pts if q != "still"]
            if inter:
                ax.plot([t for t, _ in inter], [l for _, l in inter], ".", ms=2.5, color=cmap(i), alpha=0.8,
                        label=f"{kind}{key[1]}" if len(keys) <= 8 else None)
            still = [(t, l) for t, l, q in pts if q == "still" and kind == "ws"]
            if still:
                ax.plot([t for t, _ in still], [l for _, l in still], "x", ms=6, color="crimson")
        block = res.get(kind) or {}
        lat = block.get("latency_ms") or {}
        n = block.get("clients", 0)
        label = "REST" if kind == "rest" else "WebSocket"
        ax.set_title(title or f"{label}: {n} client{'s' if n != 1 else ''}, {block.get('fps', 0):.1f} frames/s, "
                     f"p50 {f1(lat.get('p50'))} / p95 {f1(lat.get('p95'))} ms", fontsize=8)
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("time (s)", fontsize=8)
        ax.set_ylabel(f"{label} latency (ms)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", alpha=0.3)
        if keys and len(keys) <= 8:
            ax.legend(fontsize=6, loc="upper right", ncol=2)


def plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    kinds = [k for k in ("rest", "ws") if res.get(k)]
    fig, axes = plt.subplots(len(kinds) or 1, 1, figsize=(8, 3.2 * max(1, len(kinds))), squeeze=False)
    draw({k: axes[i][0] for i, k in enumerate(kinds)}, res)
    a = res["args"]
    fig.suptitle(f"latency over time: {a['dataset']} {a['width']}x{a['height']} {a['format']} "
                 f"(WS: dots interactive, x still after rest)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def compact(o: Any) -> Any:
    """Floats to 4 significant digits (sizes of the JSON, not precision of the measurement)."""
    if isinstance(o, float):
        return float(f"{o:.4g}")
    if isinstance(o, dict):
        return {k: compact(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [compact(v) for v in o]
    return o


def dump_json(res: dict[str, Any]) -> str:
    """Indented, but one line per frame in `series` (thousands of rows)."""
    res = compact(res)
    head = json.dumps({k: v for k, v in res.items() if k != "series"}, indent=1)
    rows = ",\n  ".join(json.dumps(r) for r in res.get("series", []))
    return head[:-2] + f',\n "series": [\n  {rows}\n ]\n}}\n'


# ---------------------------------------------------------------- command line
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", default="http://127.0.0.1:8000", help="the service (all traffic goes here only)")
    ap.add_argument("--rest", type=int, default=1, metavar="N", help="REST clients orbiting back to back (default 1)")
    ap.add_argument("--ws", type=int, default=0, metavar="M", help="WebSocket clients dragging (default 0)")
    ap.add_argument("--seconds", type=float, default=20.0, metavar="S", help="length of the run (default 20)")
    ap.add_argument("--dataset", default="cthead", metavar="NAME")
    ap.add_argument("--size", default="256x256", metavar="WxH")
    ap.add_argument("--format", choices=("png", "jpeg", "raw"), default="png",
                    help="REST frames' format; WS still frames too (raw: the server's default, png)")
    ap.add_argument("--orbit-step", type=float, default=1.0, metavar="DEG", help="azimuth step per frame / update")
    ap.add_argument("--ws-hz", type=float, default=60.0, metavar="HZ", help="WebSocket view updates per second")
    ap.add_argument("--retry-after", choices=("honour", "ignore"), default="honour",
                    help="on 429/503: wait Retry-After (honour) or retry at once (ignore)")
    ap.add_argument("--json", type=Path, metavar="OUT.json", help="write every figure here")
    ap.add_argument("--plot", type=Path, metavar="OUT.png", help="latency over time per client kind")
    ap.add_argument("--transfer-function", default=None, help="preset (default: the data set's own, e.g. ct-bone)")
    ap.add_argument("--elevation", type=float, default=ELEVATION)
    ap.add_argument("--still-timeout", type=float, default=5.0, metavar="S",
                    help="longest wait for a WS client's still frame after its rest (default 5)")
    ap.add_argument("--server-pid", type=int, default=None, help="the server's pid (default: the listener on the port)")
    ap.add_argument("--token", default=None, help="send `Authorization: Bearer TOKEN` (a service with an API token)")
    ap.add_argument("--no-warm-up", action="store_true", help="no warm-up render before the clock starts")
    ap.add_argument("--client", choices=("raw", "httpx"), default=None,
                    help="REST clients' HTTP: raw (asyncio streams, keep-alive, the least CPU; http:// only) or httpx "
                         "(default raw for http://, httpx for https://)")
    ap.add_argument("--loop", choices=("uvloop", "asyncio"), default="uvloop",
                    help="the load test's event loop (default uvloop when installed: less CPU per message)")
    args = ap.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # as given (the JSON's "argv")
    try:
        w, h = args.size.lower().split("x")
        args.width, args.height = int(w), int(h)
    except ValueError:
        ap.error(f"--size must be WxH, got {args.size!r}")
    if args.rest < 0 or args.ws < 0 or args.rest + args.ws == 0:
        ap.error("need at least one client (--rest N and/or --ws M)")
    if args.seconds <= 0 or args.ws_hz <= 0:
        ap.error("--seconds and --ws-hz must be positive")
    if args.transfer_function is None:
        args.transfer_function = PRESETS.get(args.dataset)
    args.ws_format = args.format if args.format in ("png", "jpeg") else "png"  # /ws still frames: png|jpeg|webp
    args.url = args.url.rstrip("/")
    if args.client is None:
        args.client = "raw" if urlparse(args.url).scheme == "http" else "httpx"
    elif args.client == "raw" and urlparse(args.url).scheme != "http":
        ap.error("--client raw speaks plain http:// only")
    args.headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    return args


def run(coro: Any, loop: str = "uvloop") -> Any:
    """asyncio.run on uvloop when asked and installed, else on asyncio's own loop."""
    if loop == "uvloop":
        try:
            import uvloop
            return uvloop.run(coro)
        except ImportError:
            pass
    return asyncio.run(coro)


WARM_CLIENTS, WARM_SECONDS, WARM_PAUSE_S = 8, 1.5, 6.0


def warm_service(url: str, *, seconds: float = WARM_SECONDS, pause_s: float = WARM_PAUSE_S) -> dict[str, Any]:
    """Readies a freshly started service for measured runs, as loadtest_ab.py always did: a short load of
    WARM_CLIENTS REST clients from their own angles (the data set loaded, every principal axis encoded, the
    batches' reply slots made), then an idle pause, in which rank 0 calibrates the quality settings (it
    calibrates only while no request waits). Without it the first case ran beside the calibration: the suite's
    one REST client got 203 frames/s (1.2 ms of server and 6.0 ms of rank CPU a frame) where a warm one gets
    260-280 (0.7 and 4.5 ms), which made 8 clients look 1.69x one. Returns the warm-up's result; raises when
    it had errors or no frame."""
    args = parse_args(["--url", url, "--rest", str(WARM_CLIENTS), "--ws", "0", "--seconds", f"{seconds:g}",
                       "--dataset", "cthead", "--size", "256x256", "--format", "png"])
    res = run(run_load(args), args.loop)
    if res["errors"]["total"] or not res["total"]["frames"]:
        raise RuntimeError(f"the warm-up load of {url} failed: {res['total']['frames']} frames, errors {res['errors']}")
    time.sleep(pause_s)
    return res


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    res = run(run_load(args), args.loop)
    res["args"] = {k: (str(v) if isinstance(v, Path) else v) for k, v in res["args"].items()
                   if k not in ("token", "headers", "argv")}
    print_table(res)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(dump_json(res))
    if args.plot:
        plot(res, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
