"""The network model of docs/scaling.md: a compositing trace replayed with a start-up time and a per-byte time.

bench_scaling records, per rank, every message its compositing strategy sends or receives and the
thread CPU time between them (mpi_backend/bench/bench_scaling_trace.h). `replay` runs those events
on a Hockney model, the paper's own (Lin-Yang-Chung sec. 3.3: T_s start-up, T_p per byte):

  - a message of b bytes costs T_s + b T_p at the sender and at the receiver; each rank sends one
    message at a time and receives one at a time (one port each way), so a root gathering P - 1
    pieces pays (P - 1) T_s + sum(b) T_p, Eq. (10);
  - a receive completes at max(receiver's clock, sender's start) + T_s + b T_p;
  - sendrecv sends and receives at once (full duplex);
  - gatherv is what mpi_comm.cpp does: an Allgather of the 8-byte counts (recursive doubling:
    ceil(log2 P) T_s + 8 (P - 1) T_p after the last rank arrives), then a linear Gatherv in which
    ranks with nothing to send send nothing;
  - compute events advance the rank's clock by their (measured) seconds times `compute_scale`.

Predicted frame time = slowest rank's module render + the compositing stage (the replay's finish
time on rank 0, which holds the image), as the paper's T_total = T_shear-warp + T_composite.
"""
from __future__ import annotations

import math
from collections import defaultdict, deque
from dataclasses import dataclass


@dataclass(frozen=True)
class Network:
    name: str      # short label
    ts: float      # start-up time per message, seconds
    tp: float      # time per byte, seconds
    source: str    # where the figures come from


@dataclass
class Replay:
    finish: list[float]      # per rank, seconds
    last_gather: float       # rank 0's clock when its last gatherv's transfers begin (0: none)

    @property
    def composite(self) -> float:  # the stage's time: rank 0 holds the final image
        return self.finish[0]


def replay(trace: list[list[list]], net: Network, compute_scale: float = 1.0) -> Replay:
    P = len(trace)
    t = [0.0] * P
    at = [0] * P
    queues: dict[tuple[int, int], deque] = defaultdict(deque)  # (src, dst) -> (sender's start, bytes)
    posted = [False] * P     # sendrecv: its send is out, its receive pending
    send_done = [0.0] * P
    gathers = [0] * P        # gatherv calls completed per rank
    arrivals: dict[int, dict[int, float]] = defaultdict(dict)
    sync: dict[int, float] = {}
    last_gather = 0.0
    allgather = (math.ceil(math.log2(P)) if P > 1 else 0) * net.ts + 8 * (P - 1) * net.tp
    progress = True
    while progress:
        progress = False
        for r in range(P):
            ev = trace[r]
            while at[r] < len(ev):
                e = ev[at[r]]
                k = e[0]
                if k == "c":
                    t[r] += e[1] * compute_scale
                elif k == "s":
                    queues[(r, e[1])].append((t[r], e[2]))
                    t[r] += net.ts + e[2] * net.tp
                elif k == "r":
                    q = queues[(e[1], r)]
                    if not q:
                        break
                    start, b = q.popleft()
                    t[r] = max(t[r], start) + net.ts + b * net.tp
                elif k == "x":
                    if not posted[r]:
                        queues[(r, e[1])].append((t[r], e[2]))
                        send_done[r] = t[r] + net.ts + e[2] * net.tp
                        posted[r] = True
                    q = queues[(e[3], r)]
                    if not q:
                        break
                    start, b = q.popleft()
                    t[r] = max(send_done[r], max(t[r], start) + net.ts + b * net.tp)
                    posted[r] = False
                elif k == "g":
                    g = gathers[r]
                    arrivals[g].setdefault(r, t[r])
                    if len(arrivals[g]) < P:
                        break
                    if g not in sync:
                        sync[g] = max(arrivals[g].values()) + allgather
                    root = e[1]
                    if r == root:
                        t[r] = sync[g] + sum(net.ts + b * net.tp for b in e[3] if b > 0)
                        if r == 0:
                            last_gather = sync[g]
                    else:
                        t[r] = sync[g] + (net.ts + e[2] * net.tp if e[2] > 0 else 0.0)
                    gathers[r] += 1
                else:
                    raise ValueError(f"unknown trace event {e!r}")
                at[r] += 1
                progress = True
    stuck = [r for r in range(P) if at[r] < len(trace[r])]
    if stuck:
        raise RuntimeError(f"trace replay deadlocked: ranks {stuck[:8]} wait for messages never sent")
    return Replay(finish=t, last_gather=last_gather)


def slowest_render(run: dict) -> float:
    """Slowest rank's module render, seconds (measured thread CPU time)."""
    return max(k["cpu_ms"] for k in run["ranks"]) / 1e3


def frame(run: dict, net: Network, compute_scale: float = 1.0) -> dict:
    """Predicted times of one run, seconds: render (slowest rank), composite, its parts, total."""
    rep = replay(run["trace"], net, compute_scale)
    render = slowest_render(run) * compute_scale
    return {"render": render, "composite": rep.composite, "before_merge": rep.last_gather,
            "merge": rep.composite - rep.last_gather, "total": render + rep.composite}


def fit_hockney(points: list[tuple[float, float, float]]) -> tuple[float, float]:
    """Least squares of y = ts * a + tp * b over (a, b, y): the start-up count and the bytes of each row."""
    saa = sum(a * a for a, _, _ in points)
    sbb = sum(b * b for _, b, _ in points)
    sab = sum(a * b for a, b, _ in points)
    say = sum(a * y for a, _, y in points)
    sby = sum(b * y for _, b, y in points)
    det = saa * sbb - sab * sab
    return (say * sbb - sby * sab) / det, (saa * sby - sab * say) / det


# The paper's measured T_composite of the 1D-partition method on the IBM SP2 (Tables 2 and 3, ms).
PAPER_T_COMPOSITE = {
    "brain_small": (range(10, 16), [2.190, 2.266, 2.329, 2.394, 2.434, 2.451]),
    "head_small": (range(10, 16), [2.038, 2.148, 2.279, 2.288, 2.329, 2.378]),
    "brain_large": (range(14, 20), [3.457, 3.482, 3.513, 3.527, 3.553, 3.581]),
    "head_medium": (range(14, 20), [3.486, 3.599, 3.641, 3.717, 3.791, 3.806]),
    "head_large": (range(14, 20), [3.816, 3.985, 4.014, 4.198, 4.487, 4.635]),
    "engine": (range(14, 20), [3.557, 3.652, 3.695, 3.784, 3.812, 3.859]),
}
# The paper's T_shear-warp of the 1D method at P = 16 (Table 3, ms) for the compute scale of "sp2-paced".
PAPER_T_SHEAR_WARP_P16 = {"brain_large": 73.434, "head_medium": 119.111, "head_large": 131.033, "engine": 40.924}
PAPER_IMAGE_BYTES = 256 * 256  # "Each image is grayscale and contains 256x256 pixels": one byte a pixel


def sp2_network() -> Network:
    """T_s and T_p the paper's own numbers imply, by Eq. (10): T_composite = (n^2 - eps) T_p + (P - 1) T_s.
    T_s: the median over the six samples of the slope of T_composite against P (Tables 2-3: one more
    processor adds one start-up; eps's change, n^2 / (P (P + 1)) bytes, is negligible). T_p: the
    median over every row of (T_composite - (P - 1) T_s) / (n^2 - eps), with n^2 the 256x256 8-bit
    final image and eps the root's strip, n^2 / P. (A joint least-squares fit is degenerate: the
    samples differ by more than P changes them, and gives a negative T_p.)"""
    slopes, rows = [], []
    for ps, ms in PAPER_T_COMPOSITE.values():
        xs = list(ps)
        mx, my = sum(xs) / len(xs), sum(ms) / len(ms)
        slopes.append(sum((x - mx) * (y - my) for x, y in zip(xs, ms)) / sum((x - mx) ** 2 for x in xs) / 1e3)
        rows += list(zip(xs, ms))
    ts = _median(slopes)
    tp = _median([(y / 1e3 - (P - 1) * ts) / (PAPER_IMAGE_BYTES * (1 - 1 / P)) for P, y in rows])
    return Network("sp2", ts, tp, "the paper's T_composite (Tables 2-3) read through Eq. (10): T_s = median "
                   "slope against P, T_p = median of the rest per byte of the 256x256 8-bit image")


def _median(v: list[float]) -> float:
    v = sorted(v)
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def eq13_bound(t1: float, ts: float) -> float:
    """Where Eq. (12)'s gain of one more processor, T_1 / (P (P + 1)), falls to T_s: P (P + 1) = T_1 / T_s.
    (The paper goes on to sqrt(n) by dropping T_1; this is the bound its own Eq. 12 gives.)"""
    return (-1 + math.sqrt(1 + 4 * t1 / ts)) / 2
