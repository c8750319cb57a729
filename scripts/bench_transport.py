#!/usr/bin/env python3
"""bench_transport.py: what one request costs on its way to the pool and back, beside what the host allows.

Issue 8 asks for the per-request cost that limits P = 2 against P = 1 at 256x256 to be measured and shrunk.
bench_parallel splits it into server, transport and client; this benchmark takes the transport apart, on the
same host, in interleaved rounds (each round measures every part once, in turn; medians over the rounds):

1. host floor: a 32-byte message and its echo between two processes over a Unix socket pair (two wake-ups);
2. ZeroMQ: the same message between two processes over ipc:// with a DEALER and a ROUTER, as the server and
   rank 0 talk (each side's ZeroMQ I/O thread adds a hand-over each way);
3. the pool (swpool at each P of --ranks, replicated residency, error estimates off): a ping's round trip
   (rank 0 answers it without the engine), and a render's round trip less the reply's own timings_ms.total
   (rank 0's request handling outside the frame, the header's JSON, the payload's copies: this client
   takes the image as a ZeroMQ frame; the server takes it from the reply ring instead).

Writes results/bench/transport.{json,md} (--out-dir). Usage:
  .venv/bin/python scripts/bench_transport.py [--ranks 1,2] [--rounds 5] [--messages 2000] [--frames 200]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import sys
import time
from pathlib import Path

import zmq

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import bench_pool  # noqa: E402  (its Pool launcher and render header)
from bench_parallel import PRESETS, cpu_info, git_commit  # noqa: E402

MESSAGE = b"x" * 32


def log(*parts) -> None:
    print(*parts, file=sys.stderr, flush=True)


def echo_child(run) -> int:
    """Forks a child that runs `run()` and exits; returns its pid."""
    pid = os.fork()
    if pid == 0:
        try:
            run()
        finally:
            os._exit(0)
    return pid


def socketpair_rtt_us(messages: int) -> float:
    """Median round trip of MESSAGE over an AF_UNIX stream socket pair between two processes (us)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)

    def serve() -> None:
        a.close()
        while (m := b.recv(64)):
            b.sendall(m)

    pid = echo_child(serve)
    b.close()
    times = []
    try:
        for _ in range(messages):
            t0 = time.perf_counter()
            a.sendall(MESSAGE)
            got = 0
            while got < len(MESSAGE):
                got += len(a.recv(64))
            times.append(time.perf_counter() - t0)
    finally:
        a.close()
        os.waitpid(pid, 0)
    return statistics.median(times[messages // 10:]) * 1e6


def zmq_rtt_us(messages: int, endpoint: str) -> float:
    """Median round trip of MESSAGE between a DEALER and a ROUTER over `endpoint` in two processes (us)."""
    def serve() -> None:
        ctx = zmq.Context()
        router = ctx.socket(zmq.ROUTER)
        router.setsockopt(zmq.LINGER, 0)
        router.bind(endpoint)
        while True:
            frames = router.recv_multipart()
            router.send_multipart(frames)
            if frames[-1] == b"stop":
                time.sleep(0.2)
                return

    pid = echo_child(serve)
    ctx = zmq.Context()
    dealer = ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(endpoint)
    times = []
    try:
        dealer.send_multipart([b"", MESSAGE])  # the connection is up once the first echo is back
        dealer.recv_multipart()
        for _ in range(messages):
            t0 = time.perf_counter()
            dealer.send_multipart([b"", MESSAGE])
            dealer.recv_multipart()
            times.append(time.perf_counter() - t0)
        dealer.send_multipart([b"", b"stop"])
        dealer.recv_multipart()
    finally:
        dealer.close(0)
        ctx.term()
        os.waitpid(pid, 0)
    return statistics.median(times[messages // 10:]) * 1e6


def pool_figures(pool: bench_pool.Pool, frames: int, size: int) -> dict:
    """A ping's round trip, and a static render's round trip against its reply's total (ms, medians)."""
    header = bench_pool.render_header("cthead", PRESETS["cthead"], 30.0, 15.0, size, "auto", "raw", 0.95)
    ping, rt, total = [], [], []
    for _ in range(frames):
        t0 = time.perf_counter()
        pool.request({"type": "ping"})
        ping.append((time.perf_counter() - t0) * 1e3)
        reply, _, ms = pool.request(header)
        rt.append(ms)
        total.append(reply["timings_ms"]["total"])
    return {"ping_ms": statistics.median(ping), "render_round_trip_ms": statistics.median(rt),
            "render_total_ms": statistics.median(total),
            "render_outside_total_ms": statistics.median([a - b for a, b in zip(rt, total)])}


def run(args: argparse.Namespace) -> dict:
    res: dict = {"benchmark": "transport: one request's way to the pool and back (issue 8)",
                 "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "git_commit": git_commit(),
                 "machine": {"cores": os.cpu_count(), **cpu_info(), "platform": platform.platform(),
                             "loadavg_start": list(os.getloadavg())},
                 "settings": {"ranks": args.ranks, "rounds": args.rounds, "messages": args.messages,
                              "frames": args.frames, "size": args.size, "message_bytes": len(MESSAGE),
                              "swpool": str(args.swpool)},
                 "rounds": []}
    pools = {}
    try:
        for P in args.ranks:
            pools[P] = bench_pool.Pool(str(args.swpool), str(args.data_dir), P, tag="transport",
                                       extra_args=["--residency", "replicated", "--estimate", "0"])
            header = bench_pool.render_header("cthead", PRESETS["cthead"], 30.0, 15.0, args.size, "auto", "raw", 0.95)
            for _ in range(20):  # load, classification and every encoding before the clock
                pools[P].request(header)
        for r in range(args.rounds):
            row = {"socketpair_rtt_us": socketpair_rtt_us(args.messages),
                   "zmq_ipc_rtt_us": zmq_rtt_us(args.messages, f"ipc:///tmp/sw-bench-transport-{os.getpid()}.sock"),
                   "pools": {str(P): pool_figures(pool, args.frames, args.size) for P, pool in pools.items()}}
            res["rounds"].append(row)
            log(f"round {r}: socketpair {row['socketpair_rtt_us']:.1f} us, zmq {row['zmq_ipc_rtt_us']:.1f} us, "
                + ", ".join(f"P={P} ping {v['ping_ms']:.3f} ms outside total {v['render_outside_total_ms']:.3f} ms"
                            for P, v in row["pools"].items()))
    finally:
        for pool in pools.values():
            pool.stop()
    med = statistics.median
    rounds = res["rounds"]
    res["summary"] = {
        "socketpair_rtt_us": med([r["socketpair_rtt_us"] for r in rounds]),
        "zmq_ipc_rtt_us": med([r["zmq_ipc_rtt_us"] for r in rounds]),
        "pools": {str(P): {k: med([r["pools"][str(P)][k] for r in rounds]) for k in rounds[0]["pools"][str(P)]}
                  for P in args.ranks}}
    res["summary"]["zmq_over_socketpair_us"] = res["summary"]["zmq_ipc_rtt_us"] - res["summary"]["socketpair_rtt_us"]
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    return res


def write_report(res: dict, out: Path) -> None:
    s, m = res["summary"], res["machine"]
    lines = [
        "# One request's way to the pool and back\n",
        f"`.venv/bin/python scripts/bench_transport.py` (issue 8), {res['started']}, commit "
        f"{str(res.get('git_commit'))[:10]}; {m['cores']} cores ({m.get('cpu')}, family {m.get('cpu_family')}); "
        f"load average {m['loadavg_start'][0]:.2f} at start, {m['loadavg_end'][0]:.2f} at end; "
        f"{len(res['rounds'])} interleaved rounds, medians over them.\n",
        "| what | round trip |",
        "|---|---|",
        f"| {len(MESSAGE)} bytes and back over a Unix socket pair, two processes (the host's floor) | "
        f"{s['socketpair_rtt_us']:.1f} us |",
        f"| the same over ZeroMQ ipc://, DEALER to ROUTER, two processes | {s['zmq_ipc_rtt_us']:.1f} us "
        f"(+{s['zmq_over_socketpair_us']:.1f} us: the I/O threads' hand-overs) |",
    ]
    for P, v in s["pools"].items():
        lines.append(f"| P = {P}: a ping to rank 0 | {1e3 * v['ping_ms']:.1f} us |")
        lines.append(f"| P = {P}: a static cthead {res['settings']['size']}x{res['settings']['size']} raw render, "
                     f"less its reply's total ({v['render_total_ms']:.3f} ms) | {1e3 * v['render_outside_total_ms']:.1f} us |")
    lines.append("")
    lines.append("Per round: " + "; ".join(
        f"socketpair {r['socketpair_rtt_us']:.1f}, zmq {r['zmq_ipc_rtt_us']:.1f}, "
        + ", ".join(f"P={P} ping {1e3 * v['ping_ms']:.1f} / outside {1e3 * v['render_outside_total_ms']:.1f}"
                    for P, v in r["pools"].items()) for r in res["rounds"]) + " (us).")
    lines.append("")
    (out / "transport.md").write_text("\n".join(lines) + "\n")
    (out / "transport.json").write_text(json.dumps(res, indent=1) + "\n")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ranks", default="1,2", type=lambda s: [int(x) for x in s.split(",")])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--messages", type=int, default=2000, help="echoes per round of each socket kind")
    ap.add_argument("--frames", type=int, default=200, help="pings and renders per round and pool")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--swpool", type=Path, default=ROOT / "build" / "bin" / "swpool")
    ap.add_argument("--data-dir", type=Path, default=(ROOT / ".." / "shared" / "data").resolve())
    ap.add_argument("--out-dir", type=Path, default=ROOT / "results" / "bench")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    res = run(args)
    write_report(res, args.out_dir)
    log(f"wrote {args.out_dir / 'transport.md'} and transport.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
