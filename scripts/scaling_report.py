#!/usr/bin/env python3
"""scaling_report.py: Lin-Yang-Chung's Tables 2-5 and Figs. 10-11 on this machine, measured plus modelled.

One command regenerates everything under results/scaling/ (docs/scaling.md explains the method):

  1. the paper's samples (scripts/paper_data.py -> var/paper_data/);
  2. the network calibration: MPI ping-pong (bin/pingpong) over loopback (shared memory; TCP on lo)
     and over a veth pair between two network namespaces made here and deleted in every case
     (swpaperA/B, 10.253.0.0/24; needs root and iproute2), each fitted to T(b) = T_s + b T_p; plus the
     IBM SP2 figures the paper's Tables 2-3 imply (scripts/scaling_model.py sp2_network);
  3. measured frames across the two namespaces and on one host: swrender --method 1d under mpirun at
     P = 1, 2, 4 (3-degree steps from the model's view), to place on the model's curve;
  4. bin/bench_scaling pinned to one core: every rank's module work (thread CPU time) and its exact
     compositing trace per sample, view, method and P (-> var/scaling/bench_scaling.json);
  5. the model (scaling_model.py: trace replayed with T_s, T_p) and the tables and plots.

Usage: .venv/bin/python scripts/scaling_report.py [--build build] [--skip-bench] [--skip-network] [--skip-balanced] [--extension-only]
  --skip-bench / --skip-network / --skip-balanced reuse var/scaling/*.json from an earlier run (the balanced
  extension is its own bench run, var/scaling/bench_balanced.json: the four methods interleaved, work only).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import paper_data  # noqa: E402
import scaling_model as model  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "server"))
from app.names import PARTITION_METHODS  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
VAR = REPO / "var" / "scaling"
OUT = REPO / "results" / "scaling"
MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
SHM = ["--mca", "pml", "ob1", "--mca", "btl", "self,vader"]
NS = ("swpaperA", "swpaperB")
NS_ADDR = ("10.253.0.1", "10.253.0.2")
NS_SUBNET = "10.253.0.0/24"
VETH = ("swpaperva", "swpapervb")
PAPER_METHODS = {"m1": "slice", "m2": "volume", "m3": "sheared", "m4": "1d"}
SAMPLES = paper_data.SAMPLES
BALANCED = ("1d-balanced", "2d-balanced")
MAIN_METHODS = tuple(m for m in PARTITION_METHODS if m not in BALANCED)
BENCH_ARGS = ["--methods", ",".join(MAIN_METHODS), "--views", "30:15,125:-20,60:40", "--ranks", "1-20,24,28,32,40,48,56,64",
              "--sparse-ranks", "1,2,4,8,12,16,24,32,48,64", "--repeats", "5", "--composite-repeats", "2"]
# The extension: the balanced methods against the paper's 1D and 2D, every P >= 8, work only, the four methods
# measured interleaved at each P (var/scaling/bench_balanced.json).
# 1d@v / 2d@v: the paper's cuts on cut axis v (the balanced methods' usual choice), to tell the axis from the cuts.
BALANCED_ARGS = ["--work-only", "--methods", "1d,2d,1d@v,2d@v,1d-balanced,2d-balanced", "--views", "30:15,125:-20,60:40",
                 "--ranks", "8-20,24,28,32,40,48,56,64", "--grids", "", "--repeats", "5"]
TWO_HOST_SAMPLE = "brain_large"


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    print("+", " ".join(str(c) for c in cmd), flush=True)
    return subprocess.run([str(c) for c in cmd], check=True, text=True, capture_output=True,
                          env={**os.environ, **MPI_ENV}, **kw)


# ------------------------------------------------------------------ network namespaces
class TwoNamespaces:
    """Namespaces swpaperA/B joined by a veth pair; deleted on exit, on an exception and on SIGTERM/SIGINT."""

    def __enter__(self):
        self._old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        self.delete()  # leftovers of a killed run
        ip = ["ip"]
        for ns in NS:
            run(ip + ["netns", "add", ns])
        run(ip + ["link", "add", VETH[0], "type", "veth", "peer", "name", VETH[1]])
        for ns, dev, addr in zip(NS, VETH, NS_ADDR):
            run(ip + ["link", "set", dev, "netns", ns])
            run(ip + ["-n", ns, "addr", "add", f"{addr}/24", "dev", dev])
            run(ip + ["-n", ns, "link", "set", dev, "up"])
            run(ip + ["-n", ns, "link", "set", "lo", "up"])
        self.dir = Path(tempfile.mkdtemp(prefix="swpaper-"))
        self.agent = self.dir / "agent.sh"
        # Open MPI's launch agent: `agent HOST cmd...` runs cmd inside HOST's namespace instead of over ssh.
        cases = "".join(f"  {a}) ns={n} ;;\n" for a, n in zip(NS_ADDR, NS))
        self.agent.write_text("#!/bin/sh\nhost=$1; shift\ncase $host in\n" + cases +
                              "  *) echo \"agent: unknown host $host\" >&2; exit 1 ;;\nesac\n"
                              "exec ip netns exec $ns sh -c \"$*\"\n")
        self.agent.chmod(0o755)
        return self

    def hostfile(self, slots: int) -> Path:
        p = self.dir / f"hosts{slots}"
        p.write_text("".join(f"{a} slots={slots}\n" for a in NS_ADDR))
        return p

    def mpirun(self, np: int, slots: int) -> list[str]:
        # --bind-to none: each "host" would bind its first rank to core 0, and two busy-polling ranks on
        # one core turn a ping-pong's 5 us into milliseconds of time slices.
        return ["ip", "netns", "exec", NS[0], "mpirun", "-np", str(np), "--hostfile", str(self.hostfile(slots)),
                "--oversubscribe", "--bind-to", "none", "--mca", "plm_rsh_agent", str(self.agent), "--mca", "pml", "ob1",
                "--mca", "btl", "self,tcp", "--mca", "btl_tcp_if_include", NS_SUBNET,
                "--mca", "oob_tcp_if_include", NS_SUBNET]

    def link_bytes(self) -> int:
        """Bytes received plus sent on namespace A's end of the veth pair."""
        st = Path(f"/sys/class/net/{VETH[0]}/statistics")
        out = run(["ip", "netns", "exec", NS[0], "cat", str(st / "rx_bytes"), str(st / "tx_bytes")]).stdout.split()
        return sum(int(x) for x in out)

    @staticmethod
    def delete():
        for ns in NS:
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)
        subprocess.run(["ip", "link", "delete", VETH[0]], capture_output=True)

    def _on_signal(self, signum, frame):
        raise SystemExit(f"scaling_report: signal {signum}")

    def __exit__(self, *exc):
        self.delete()
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        for s, h in self._old.items():
            signal.signal(s, h)
        if any(ns in left for ns in NS):
            print(f"scaling_report: WARNING namespaces left: {left}", file=sys.stderr)
        return False


def pingpong(binary: Path, label: str, launcher: list[str]) -> dict:
    out = VAR / f"pingpong_{label}.json"
    r = run(launcher + [binary, "--label", label, "--max-bytes", str(1 << 20), "--json", out])
    print(r.stdout.strip().splitlines()[-1])
    return json.loads(out.read_text())


def two_host_frames(swrender: Path, launcher: list[str], np: int) -> list[float]:
    """Frame times (ms) of swrender --method 1d at 3-degree steps from az 30: the reply's render + warp +
    composite (each the slowest rank's wall time), the stages the model predicts. Its `total` (rank 0's
    wall time of the request) is not used: on this loaded machine it is mostly the idle ranks' wake-up."""
    d = VAR / "frames"
    d.mkdir(parents=True, exist_ok=True)
    # The orbit starts 120 degrees early: frame 0 classifies and encodes the axis in use, and the frames after
    # it encode the other two axes a part at a time (engine: VolumeReplica::encode_some_together; all done 32
    # frames in), work the model does not count. Frames 41-55 are the views at 33..75 degrees, as before.
    cmd = launcher + [swrender, REPO / "var" / "paper_data" / f"{TWO_HOST_SAMPLE}.json", "--method", "1d",
                      "--azimuth", "-90", "--elevation", "15", "--size", "256x256", "--tf", "mr-brain", "--ert", "0.95",
                      "--orbit", "120", "--out", d / "frame.jpg", "--json"]
    rep = json.loads(run(cmd).stdout)
    views = rep["views"][41:56]
    return [sum(v["timings_ms"][k] for k in ("render", "warp", "composite")) for v in views]


def network_step(build: Path) -> dict:
    VAR.mkdir(parents=True, exist_ok=True)
    pp, sw = build / "pingpong", build / "swrender"
    links = {"loopback-shm": pingpong(pp, "loopback-shm", ["mpirun", "-np", "2"] + SHM),
             "loopback-tcp": pingpong(pp, "loopback-tcp", ["mpirun", "-np", "2", "--mca", "pml", "ob1", "--mca", "btl",
                                                           "self,tcp", "--mca", "btl_tcp_if_include", "lo"])}
    frames = {"one-host": {}, "two-host": {}}
    loadavg = Path("/proc/loadavg").read_text().split()[0]
    for np in (1, 2, 4):
        frames["one-host"][np] = two_host_frames(sw, ["mpirun", "-np", str(np), "--oversubscribe"] + SHM, np)
    with TwoNamespaces() as tn:
        before = tn.link_bytes()
        links["veth"] = pingpong(pp, "veth", tn.mpirun(2, 1))
        for np in (2, 4):
            frames["two-host"][np] = two_host_frames(sw, tn.mpirun(np, np // 2), np)
        crossed = tn.link_bytes() - before
    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    result = {"links": links, "frames": frames, "veth_bytes_crossed": crossed, "loadavg": loadavg,
              "namespaces_left": [ns for ns in NS if ns in left], "two_host_sample": TWO_HOST_SAMPLE}
    (VAR / "network.json").write_text(json.dumps(result, indent=1) + "\n")
    return json.loads((VAR / "network.json").read_text())  # as --skip-network reads it (P keys are strings)


# ------------------------------------------------------------------ model over the bench's runs
def networks(net: dict) -> list[model.Network]:
    out = []
    for label, src in (("loopback-shm", "MPI ping-pong, 2 ranks, shared memory (vader)"),
                       ("loopback-tcp", "MPI ping-pong, 2 ranks, TCP over lo"),
                       ("veth", "MPI ping-pong, 2 ranks in two network namespaces, TCP over a veth pair")):
        j = net["links"][label]
        out.append(model.Network(label, j["ts_s"], j["tp_s_per_byte"], src))
    out.append(model.sp2_network())
    return out


PRIMARY = "veth"  # the network of the main tables: a real link between two hosts made on this machine
# The paper's shortest 2D grid (Pv, Ph) in Tables 4-5.
PAPER_BEST_GRID = {("brain_small", 16): (2, 8), ("brain_small", 32): (4, 8), ("head_large", 16): (1, 16),
                   ("head_large", 32): (2, 16)}


class Results:
    """The bench's runs indexed by (sample, view index, method, P, grid), with the model applied lazily."""

    def __init__(self, bench: dict, nets: list[model.Network]):
        self.bench = bench
        self.nets = {n.name: n for n in nets}
        self.samples = {s["name"]: s for s in bench["samples"]}
        self.index = {}
        for s in bench["samples"]:
            for vi, v in enumerate(s["views"]):
                for r in v["runs"]:
                    self.index.setdefault((s["name"], vi, r["method"], r["P"], tuple(r["grid"])), r)
                    self.index.setdefault((s["name"], vi, r["method"], r["P"], None), r)  # the default grid
        self._cache = {}

    def views(self, sample: str) -> int:
        return len(self.samples[sample]["views"])

    def ranks(self, sample: str, method: str) -> list[int]:
        return sorted({k[3] for k in self.index if k[0] == sample and k[2] == method})

    def run(self, sample, vi, method, P, grid=None):
        return self.index.get((sample, vi, method, P, grid))

    def frame(self, sample, method, P, net=PRIMARY, grid=None, scale=1.0) -> dict | None:
        """Model times (ms) averaged over the sample's views; None when not run."""
        key = (sample, method, P, net, grid, scale)
        if key not in self._cache:
            fs = []
            for vi in range(self.views(sample)):
                r = self.run(sample, vi, method, P, grid)
                if r is None:
                    self._cache[key] = None
                    return None
                fs.append(model.frame(r, self.nets[net], scale))
            self._cache[key] = {k: 1e3 * statistics.mean(f[k] for f in fs) for k in fs[0]}
        return self._cache[key]

    def slowest(self, sample, method, P, vi) -> float:
        return model.slowest_render(self.run(sample, vi, method, P)) * 1e3

    def traffic(self, sample, method, P) -> tuple[float, int]:
        """Bytes and messages of the whole frame (every rank's sends), averaged over views."""
        b, m = [], []
        for vi in range(self.views(sample)):
            t = self.run(sample, vi, method, P)["traffic"]
            b.append(sum(x["bytes_sent"] for x in t))
            m.append(sum(x["messages_sent"] for x in t))
        return statistics.mean(b), statistics.mean(m)


LINK_RATES_BITS = {"10GbE": 10e9, "1GbE": 1e9}  # scripts/two_hosts.py's tc tbf conditions


def link_network(res: Results, cond: str) -> str:
    """The network model of a results/multihost/link.json condition: veth itself when unshaped, else veth's T_s with
    T_p = 8 / rate (the tbf rate, when it is slower than the veth's own per-byte time); added to res.nets."""
    if cond not in LINK_RATES_BITS:
        return PRIMARY
    veth = res.nets[PRIMARY]
    name = f"veth@{cond}"
    res.nets[name] = model.Network(name, veth.ts, max(veth.tp, 8 / LINK_RATES_BITS[cond]),
                                   f"veth's T_s, T_p = 8 / ({cond} rate)")
    return name


def sp2_scale(res: Results) -> float:
    """Compute scale making our 1D T_shear-warp at P = 16 the paper's (Table 3, median of the samples)."""
    ratios = []
    for s, paper_ms in model.PAPER_T_SHEAR_WARP_P16.items():
        f = res.frame(s, "1d", 16, "sp2")
        if f:
            ratios.append(paper_ms / f["render"])
    return statistics.median(ratios)


# ------------------------------------------------------------------ tables
def md_table(head: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def f3(x):
    return "-" if x is None else f"{x:.3f}"


def table_1d(res: Results, samples: list[str], ps: list[int], net: str) -> str:
    rows = []
    for s in samples:
        d = res.samples[s]["dims"]
        fr = [res.frame(s, "1d", P, net) for P in ps]
        rows.append([f"{s} {d[0]}x{d[1]}x{d[2]}", "T_shear-warp (measured)"] + [f3(f["render"]) for f in fr])
        rows.append(["", "T_composite (model)"] + [f3(f["composite"]) for f in fr])
        rows.append(["", "**T_total**"] + [f"**{f['total']:.3f}**" for f in fr])
    return md_table(["sample", "P"] + [str(P) for P in ps], rows)


def table_grids(res: Results, samples: list[str], P: int, net: str) -> str:
    grids = [(pv, P // pv) for pv in range(1, P + 1) if P % pv == 0]
    rows = []
    for s in samples:
        fr = [res.frame(s, "2d", P, net, g) for g in grids]
        one = res.frame(s, "1d", P, net)
        best = min(range(len(grids)), key=lambda i: fr[i]["total"])
        rows.append([s, "T_shear-warp (measured, slowest rank)"] + [f3(f["render"]) for f in fr] + [f3(one["render"])])
        rows.append(["", "T_warp + v-composite (model)"] + [f3(f["before_merge"]) for f in fr] +
                    [f3(one["before_merge"])])
        rows.append(["", "T_h-merge (model)"] + [f3(f["merge"]) for f in fr] + [f3(one["merge"])])
        rows.append(["", "**T_total**"] + [(f"**{f['total']:.3f}**" if i == best else f"{f['total']:.3f}")
                                            for i, f in enumerate(fr)] + [f3(one["total"])])
    return md_table(["sample", "Pv x Ph"] + [f"{a}x{b}" for a, b in grids] + [f"1D P = {P}"], rows)


def table_networks(nets: list[model.Network], scale: float) -> str:
    rows = [[n.name, f"{n.ts * 1e6:.2f}", f"{n.tp * 1e9:.3f}", f"{1e-6 / n.tp:.0f}", n.source] for n in nets]
    rows.append(["sp2-paced", rows[-1][1], rows[-1][2], rows[-1][3],
                 f"sp2's network, and every measured compute time multiplied by {scale:.1f} (our 1D T_shear-warp at "
                 "P = 16 made the paper's, Table 3, median of four samples): the SP2's balance of work to messages"])
    return md_table(["network", "T_s (us)", "T_p (ns/byte)", "MB/s", "source"], rows)


# ------------------------------------------------------------------ claims
def best_p(res: Results, s: str, method: str, net: str, scale: float = 1.0) -> tuple[int, float]:
    ps = res.ranks(s, method)
    t = {P: res.frame(s, method, P, net, None, scale)["total"] for P in ps}
    P = min(t, key=t.get)
    return P, t[P]


def knee(res: Results, s: str, net: str, scale: float = 1.0) -> int:
    """Smallest P whose 1D total is within 5% of the shortest over P = 1..64: where adding processors stops
    paying (a per-step threshold would follow the measurement noise of single P values)."""
    ps = res.ranks(s, "1d")
    t = {P: res.frame(s, "1d", P, net, None, scale)["total"] for P in ps}
    best = min(t.values())
    return min(P for P in ps if t[P] <= 1.05 * best)


def claims(res: Results, nets: list[model.Network], scale: float) -> tuple[str, dict]:
    lines, data = [], {}
    names = [n.name for n in nets] + ["sp2-paced"]

    def netscale(n):
        return ("sp2", scale) if n == "sp2-paced" else (n, 1.0)

    # Claim 1: Eq. 13.
    lines.append("### Claim 1: the 1D method stops improving near P = sqrt(n) (Eq. 13)\n")
    rows = []
    for s in SAMPLES:
        n = res.samples[s]["n"]
        row = [s, n, f"{math.sqrt(n):.1f}"]
        for name in names:
            net, sc = netscale(name)
            stop = knee(res, s, net, sc)
            bp, bt = best_p(res, s, "1d", net, sc)
            t1 = res.frame(s, "1d", 1, net, None, sc)["total"] / 1e3
            row.append(f"{stop} / {bp} / {model.eq13_bound(t1, res.nets[net].ts):.0f}")
            data.setdefault("claim1", {}).setdefault(s, {})[name] = {"stops": stop, "best": bp}
        rows.append(row)
    lines.append("Per network: the smallest P within 5% of the shortest 1D total / the P of the shortest 1D total "
                 "over P = 1..64 / the bound Eq. (12) itself gives, P(P+1) = T_1 / T_s.\n")
    lines.append(md_table(["sample", "n", "sqrt(n)"] + names, rows))
    c1 = data["claim1"]
    near = [s for s in SAMPLES if 0.5 <= c1[s][PRIMARY]["stops"] / math.sqrt(res.samples[s]["n"]) <= 2]
    lines.append(f"\nVerdict ({PRIMARY}): the 1D total comes within 5% of its best at P = "
                 f"{min(c1[s][PRIMARY]['stops'] for s in SAMPLES)}..{max(c1[s][PRIMARY]['stops'] for s in SAMPLES)} "
                 f"and is shortest at P = {min(c1[s][PRIMARY]['best'] for s in SAMPLES)}.."
                 f"{max(c1[s][PRIMARY]['best'] for s in SAMPLES)}; that knee is within a factor 2 of sqrt(n) for "
                 f"{len(near)} of {len(SAMPLES)} samples ({', '.join(near) or 'none'}).")
    # Claim 2: 2D beyond the threshold.
    lines.append("\n### Claim 2: beyond the threshold the 2D method wins when P_h is close to sqrt(n) (Tables 4-5)\n")
    rows = []
    for s in ("brain_small", "head_large"):
        for P in (16, 32):
            for name in names:
                net, sc = netscale(name)
                grids = [(pv, P // pv) for pv in range(1, P + 1) if P % pv == 0]
                t = {g: res.frame(s, "2d", P, net, g, sc)["total"] for g in grids}
                g = min(t, key=t.get)
                one = res.frame(s, "1d", P, net, None, sc)["total"]
                rows.append([s, P, name, f"{g[0]}x{g[1]}", f"{t[g]:.3f}", f"{one:.3f}",
                             "2D" if t[g] < one else "1D", f"{math.sqrt(res.samples[s]['n']):.1f}"])
                data.setdefault("claim2", []).append({"sample": s, "P": P, "net": name, "best_grid": g,
                                                      "best_2d_ms": t[g], "1d_ms": one})
    lines.append(md_table(["sample", "P", "network", "best Pv x Ph", "its T_total (ms)", "1D T_total (ms)", "winner",
                           "sqrt(n)"], rows))
    prim = [c for c in data["claim2"] if c["net"] == PRIMARY]
    same = [c for c in prim if tuple(c["best_grid"]) == PAPER_BEST_GRID[(c["sample"], c["P"])]]
    wins = [c for c in prim if c["best_2d_ms"] < c["1d_ms"]]
    won = ", ".join(f"{c['sample']} P = {c['P']}" for c in wins) or "none"
    lines.append(f"\nVerdict ({PRIMARY}): the shortest grid is the paper's in {len(same)} of {len(prim)} cases "
                 f"(paper: brain_small 2x8 at P = 16 and 4x8 at 32, head_large 1x16 and 2x16); 2D beats 1D in "
                 f"{len(wins)} of {len(prim)} ({won}; paper: 3 of 4, all but head_large at P = 16).")
    noise = [abs(res.frame(c["sample"], "2d", c["P"], PRIMARY, (1, c["P"]))["total"] / c["1d_ms"] - 1) for c in prim]
    lines.append(f"A 1 x P grid is the 1D partition (merged by column_over_merge instead of merge_gatherv): their totals "
                 f"differ by {100 * min(noise):.1f}-{100 * max(noise):.1f}%, the resolution of these comparisons.")
    # Claim 3: 1D beats m1-m3.
    lines.append("\n### Claim 3: the 1D method beats slice, volume and sheared partitioning (Fig. 11)\n")
    rows = []
    for name in names:
        net, sc = netscale(name)
        for other in ("slice", "volume", "sheared"):
            wins, total, worst = 0, 0, None
            for s in SAMPLES:
                for P in res.ranks(s, other):
                    a = res.frame(s, "1d", P, net, None, sc)
                    b = res.frame(s, other, P, net, None, sc)
                    if a is None or b is None or P == 1:
                        continue
                    total += 1
                    wins += a["total"] < b["total"]
                    ratio = a["total"] / b["total"]
                    if worst is None or ratio > worst[0]:
                        worst = (ratio, s, P)
            rows.append([name, other, f"{wins}/{total}", f"{worst[0]:.2f} ({worst[1]}, P = {worst[2]})"])
            data.setdefault("claim3", []).append({"net": name, "vs": other, "wins": wins, "of": total,
                                                  "worst_ratio": worst[0], "worst_at": worst[1:]})
    lines.append("(sample, P) pairs with P > 1 where 1D's total is shorter, and 1D's worst ratio to the other.\n")
    lines.append(md_table(["network", "1D against", "1D shorter", "worst T_1D / T_other"], rows))
    prim = {c["vs"]: c for c in data["claim3"] if c["net"] == PRIMARY}
    lines.append(f"\nVerdict ({PRIMARY}): 1D is shorter than slice in {prim['slice']['wins']}/{prim['slice']['of']}, "
                 f"than volume in {prim['volume']['wins']}/{prim['volume']['of']} and than sheared in "
                 f"{prim['sheared']['wins']}/{prim['sheared']['of']} of the (sample, P > 1) pairs.")
    return "\n".join(lines), data


def time_model_fit(bench: dict) -> tuple[str, dict]:
    """Least-squares fit (relative error) of each module's CPU time on the time model's terms
    (partition/time_cost.h: T = per_module + per_slice K + per_line L + per_run R + per_sample S), and the compiled
    constants' own predictions (the bench's predicted_ms, per voxel record) against the measurement."""
    import numpy as np
    rows = []
    for s in bench["samples"]:
        for v in s["views"]:
            for r in v["runs"]:
                for k in r["ranks"]:
                    if not k["empty"]:
                        m = k["model"]
                        rows.append((s["name"], k["cpu_ms"] * 1e6, m.get("slices", 0.0), m["lines"], m["runs"],
                                     m["samples"], m["predicted_ms"] * 1e6))
    out, data = [], {}
    for label, sel in [("all samples", lambda r: True)] + [(x, (lambda x: lambda r: r[0] == x)(x)) for x in SAMPLES]:
        rs = [r for r in rows if sel(r)]
        y = np.array([r[1] for r in rs])
        X = np.array([[1, r[2], r[3], r[4], r[5]] for r in rs])
        c = np.linalg.lstsq(X / y[:, None], np.ones(len(y)), rcond=None)[0]
        rel = np.abs(X @ c - y) / y
        comp = np.abs(np.array([r[6] for r in rs]) - y) / y
        r2 = 1 - ((y - X @ c) ** 2).sum() / ((y - y.mean()) ** 2).sum()
        out.append([label, len(rs)] + [f"{x:.2f}" for x in c] + [f"{r2:.2f}", f"{100 * np.median(rel):.0f}%",
                    f"{100 * np.percentile(rel, 90):.0f}%", f"{100 * np.median(comp):.0f}%"])
        data[label] = {"coef_ns": list(c), "r2": r2, "median_rel_err": float(np.median(rel)),
                       "compiled_median_rel_err": float(np.median(comp)), "modules": len(rs)}
    head = ["fit over", "modules", "per_module ns", "per_slice ns", "per_line ns", "per_run ns", "per_sample ns", "R^2",
            "median abs error", "90th pct", "compiled constants: median abs error"]
    return md_table(head, out), data


def imbalance(run: dict) -> tuple[float, float]:
    """max/mean over the ranks of the non-transparent voxels (what the balanced cuts equalize) and of the time."""
    nt = [k["nontransparent"] for k in run["ranks"]]
    ms = [k["cpu_ms"] for k in run["ranks"]]
    return max(nt) / max(statistics.mean(nt), 1e-12), max(ms) / statistics.mean(ms)


# The goal's reading (issue 11: "at least 20% less time on the slowest rank at P >= 8 on sparse data"): per
# sample and P, the slowest rank's module render summed over the run's views (a frame sequence, the same views
# for both methods; the main tables' times are the views' mean too), 1 - T_balanced / T_paper >= 20% at every
# P >= 8. Every sample counts as sparse (5.4-21.8% non-transparent). The stricter reading, every (P, view) run
# on its own, is reported beside it: a single run is as uncertain as the same cuts measured twice (the Noise line).
GOAL = 0.2


def extension(res: Results, against=(("1d-balanced", "1d"), ("2d-balanced", "2d"))) -> tuple[str, dict]:
    """Slowest rank of the work-balanced methods against the paper's, every P, per sample (measured)."""
    rows, data = [], {}
    for s in SAMPLES:
        nt = res.samples[s]["nontransparent_fraction"]
        for bal, base in against:
            gains, per_p = [], []
            for P in res.ranks(s, bal):
                if P < 8:
                    continue
                tb = [res.slowest(s, bal, P, vi) for vi in range(res.views(s))]
                tp = [res.slowest(s, base, P, vi) for vi in range(res.views(s))]
                gains += [(1 - b / p, P, vi) for vi, (b, p) in enumerate(zip(tb, tp))]
                per_p.append((1 - sum(tb) / sum(tp), P))
            g = sorted(x[0] for x in gains)
            worst, worst_p = min(gains), min(per_p)
            holds = sum(x >= GOAL for x in g)
            imb = {}
            for m in (base, bal):
                pairs = [imbalance(res.run(s, vi, m, P)) for P in res.ranks(s, bal) if P >= 8
                         for vi in range(res.views(s))]
                imb[m] = (statistics.median(p[0] for p in pairs), statistics.median(p[1] for p in pairs))
            runs = [res.run(s, vi, bal, P) for P in res.ranks(s, bal) if P >= 8 for vi in range(res.views(s))]
            chosen = [r["cut_axis"] for r in runs]
            axes = [f"{a} {chosen.count(a)}" for a in ("u", "v") if a in chosen]
            if bal.startswith("2d"):
                same = sum(tuple(r["grid"]) == tuple(res.run(s, vi, base, P)["grid"]) for P in res.ranks(s, bal)
                           if P >= 8 for vi in range(res.views(s)) for r in [res.run(s, vi, bal, P)])
                axes.append(f"grid as {base}'s {same}/{len(runs)}")
            rows.append([s, f"{100 * nt:.1f}%", f"{bal} vs {base}",
                         f"{100 * statistics.median(x[0] for x in per_p):.1f}%",
                         f"{100 * worst_p[0]:.1f}% (P = {worst_p[1]})", "yes" if worst_p[0] >= GOAL else "no",
                         f"{100 * statistics.median(g):.1f}%",
                         f"{100 * worst[0]:.1f}% (P = {worst[1]}, view {worst[2]})", f"{100 * max(g):.1f}%",
                         f"{holds}/{len(g)}", "yes" if worst[0] >= GOAL else "no",
                         " / ".join(f"{imb[m][0]:.2f}, {imb[m][1]:.2f}" for m in (base, bal)), ", ".join(axes)])
            data.setdefault(s, {})[bal] = {"median": statistics.median(g), "worst": worst, "best": max(g),
                                           "holds": holds, "of": len(g),
                                           "per_p": {"median": statistics.median(x[0] for x in per_p),
                                                     "worst": worst_p, "holds": worst_p[0] >= GOAL,
                                                     "reductions": {P: x for x, P in per_p}}}
    head = ["sample", "non-transparent", "methods", "per P: median", "per P: worst", "goal holds (per P)",
            "per run: median", "per run: worst", "best", ">= 20%", "holds per run",
            "max/mean non-transparent, time: paper / balanced", "balanced cut axis (runs)"]
    held_p = [f"{s} {b}" for s in data for b in data[s] if data[s][b]["per_p"]["holds"]]
    held = [f"{s} {b}" for s in data for b in data[s] if data[s][b]["worst"][0] >= GOAL]
    versus = "" if against[0][1] == "1d" else f" against {against[0][1]} / {against[1][1]}"
    verdict = (f"\nVerdict{versus}: the goal (>= 20% less slowest-rank time at every P >= 8, the views summed) holds "
               f"for {len(held_p)} of {2 * len(data)} sample/method pairs ({', '.join(held_p) or 'none'}); read per "
               f"single (P, view) run it holds for {len(held)} ({', '.join(held) or 'none'}).")
    return md_table(head, rows) + verdict, data


# ------------------------------------------------------------------ plots
def plots(res: Results, net_data: dict | None, scale: float, bres: Results) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {method: f"C{n}" for n, method in enumerate(PARTITION_METHODS)}
    # Fig. 10: head_large, shear-warp (measured) and compositing (model) per method.
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for m, method in PAPER_METHODS.items():
        ps = res.ranks("head_large", method)
        fr = [res.frame("head_large", method, P) for P in ps]
        ax[0].plot(ps, [f["render"] for f in fr], "o-", color=colours[method], label=f"{m} {method}", ms=3)
        ax[1].plot(ps, [f["composite"] for f in fr], "o-", color=colours[method], label=f"{m} {method}", ms=3)
    ax[0].set_title("(a) shear-warp: slowest rank's module, MEASURED (thread CPU)")
    ax[1].set_title(f"(b) compositing: exact trace on the {PRIMARY} model, MODELLED")
    for a in ax:
        a.set_xscale("log", base=2)
        a.set_xlabel("P")
        a.set_ylabel("ms")
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle(f"Fig. 10 analogue: head (large) 256x256x225, mean of {res.views('head_large')} views, 256x256 image")
    fig.tight_layout()
    fig.savefig(OUT / "fig10_head_large.png", dpi=110)
    plt.close(fig)
    # Fig. 11: total per sample.
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for a, s in zip(axes.flat, SAMPLES):
        for m, method in list(PAPER_METHODS.items()) + [("", "2d")]:
            ps = res.ranks(s, method)
            a.plot(ps, [res.frame(s, method, P)["total"] for P in ps], "o-" if m else "--", ms=2.5,
                   color=colours[method], label=f"{m} {method}".strip())
        d = res.samples[s]["dims"]
        a.set_title(f"{s} {d[0]}x{d[1]}x{d[2]}", fontsize=10)
        a.set_xscale("log", base=2)
        a.set_xlabel("P")
        a.set_ylabel("total ms (MODELLED)")
        a.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(f"Fig. 11 analogue: total = slowest rank (measured) + compositing (modelled, {PRIMARY} network)")
    fig.tight_layout()
    fig.savefig(OUT / "fig11_total.png", dpi=110)
    plt.close(fig)
    # Network model: 1D on every network, with the measured frames.
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    s = TWO_HOST_SAMPLE
    ps = res.ranks(s, "1d")
    for name in list(res.nets) + ["sp2-paced"]:
        net, sc = ("sp2", scale) if name == "sp2-paced" else (name, 1.0)
        if name == "sp2-paced":
            continue  # another time scale entirely; in the tables
        ax.plot(ps, [res.frame(s, "1d", P, net, None, sc)["total"] for P in ps], "-", label=f"model, {name}")
    if net_data:
        for where, mk in (("one-host", "s"), ("two-host", "D")):
            fr = net_data["frames"][where]
            xs = sorted(int(p) for p in fr)
            ax.plot(xs, [min(fr[str(p)]) for p in xs], mk, ms=7,
                    label=f"MEASURED swrender, {where} (fastest of 15 frames)")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("P")
    ax.set_ylabel("frame ms")
    ax.set_title(f"1D on {s}: modelled frame time per network, measured runs placed on it", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT / "model_vs_measured.png", dpi=110)
    plt.close(fig)
    plot_balanced(bres)


def plot_balanced(res: Results) -> None:
    """Extension: slowest rank, balanced against the paper's (their own interleaved run)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for a, s in zip(axes.flat, SAMPLES):
        for method, c in (("1d", "C3"), ("1d@v", "C1"), ("1d-balanced", "C5"), ("2d", "C4"), ("2d@v", "C8"),
                          ("2d-balanced", "C6")):
            ps = res.ranks(s, method)
            a.plot(ps, [statistics.mean(res.slowest(s, method, P, vi) for vi in range(res.views(s))) for P in ps],
                   "o-" if "balanced" in method else "s--", ms=2.5, color=c, label=method)
        a.set_title(f"{s}, {100 * res.samples[s]['nontransparent_fraction']:.1f}% non-transparent", fontsize=10)
        a.set_xscale("log", base=2)
        a.set_yscale("log")
        a.set_xlabel("P")
        a.set_ylabel("slowest rank ms (MEASURED)")
        a.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Extension: the work-balanced cuts against the paper's, slowest rank's module render")
    fig.tight_layout()
    fig.savefig(OUT / "balanced_slowest.png", dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ report
def without_methods(bench: dict, methods: tuple) -> dict:
    """The bench with the runs of `methods` left out (a main bench run before the balanced cuts changed)."""
    out = dict(bench)
    out["samples"] = [{**s, "views": [{**v, "runs": [r for r in v["runs"] if r["method"] not in methods]}
                                      for v in s["views"]]} for s in bench["samples"]]
    return out


def extension_section(balanced: dict, bres: Results) -> tuple[str, dict]:
    """The extension's markdown section and its summary entries, from the balanced run alone."""
    ext_md, ext_data = extension(bres)
    axis_md, axis_data = extension(bres, (("1d-balanced", "1d@v"), ("2d-balanced", "2d@v")))
    fit_md, fit_data = time_model_fit(balanced)
    # Noise: where the default axis is v, 1d and 1d@v (2d, 2d@v) are the same cuts measured twice in one run.
    same = [res_b / res_a - 1 for s in SAMPLES for vi in range(bres.views(s)) for base in ("1d", "2d")
            for P in bres.ranks(s, base) if P >= 8 and bres.run(s, vi, base, P)["cut_axis"] == "v"
            for res_a, res_b in [(bres.slowest(s, base, P, vi), bres.slowest(s, base + "@v", P, vi))]]
    noise = sorted(abs(x) for x in same)
    cut_ms = {m: sorted(r.get("partition_ms", 0.0) for s in balanced["samples"] for v in s["views"] for r in v["runs"]
                        if r["method"] == m) for m in BALANCED}
    cut_cost = "; ".join(f"{m} {v[len(v) // 2]:.2f} ms of CPU per partition at the median (largest {v[-1]:.2f} ms)"
                         for m, v in cut_ms.items() if v)
    md = f"""## Extension: work-balanced cuts against the paper's 1D and 2D (measured)

The balanced cuts minimize the slowest module's **predicted** time (partition/time_cost.h): per module
T = per_module + per_slice K + per_line L + per_run R + per_sample S, with K the slices it walks (those with a run
among the scanlines it reads), L its (slice, scanline) visits between each slice's first and last scanline with a run
(cut u: all of them, whatever the strip's width; cut v: those among its own lines plus a halo line each side), R the
runs in its lines, S the samples composited after early ray termination, estimated per (slice, line) by a
front-to-back pass over the classified volume that follows the renderer's alpha channel (partition/view_work.h; a slab
behind another counts every non-transparent voxel: its rays start fresh), and the cut axis (u or v) whose cuts
predict the faster slowest module. The constants are per voxel record (`calibrated_time_model(SampleKind)`): grey
unshaded (the brains' mr-brain) and colour or shaded (ct-bone, engine), each fitted on the modules at or above their
run's median time (the ones that decide the slowest), time_cost.cpp says on which run.
Its own run: `bench_scaling {" ".join(a if a else '""' for a in BALANCED_ARGS)}`, the six runs' modules measured
interleaved at each P (thread CPU time, median of {balanced["settings"]["repeats"]} rounds); the paper's 1D and 2D
here come from that run, not the main one above. `2d-balanced` also chooses its grid: the Pv x Ph with the fastest
predicted slowest module among those with no more slabs (Pv) than the paper's grid on that axis, so its compositing
never takes more `over` layers than `2d`'s (last column: how often it kept `2d`'s grid). Cutting (both axes tried, 60
bisection steps each) costs {cut_cost}.

Reduction of the slowest rank's module render, 1 - T_balanced / T_paper, at every P >= 8. Goal: at least 20% at
P >= 8 on sparse data. **Reading used** ("per P"): per sample and P, the slowest rank's time summed over the
{len(balanced["settings"]["views"])} views (the same views for both methods; the main tables' times are the views' mean too),
at least 20% less at every P >= 8; every sample counts as sparse (5.4-21.8% non-transparent). "Per run" is the
stricter reading, every (P, view) run on its own: a single run is as uncertain as the Noise line below says.

{ext_md}

The same against the paper's cuts on cut axis v (`1d@v`, `2d@v` in the same run), the axis the balanced methods
chose in most runs (last column): what the balanced cuts add beyond the choice of axis. (In view 1 the paper's
default axis is v already, so there `1d` and `1d@v` are the same cuts.)

{axis_md}

Noise: where the paper's default axis is v, `1d` and `1d@v` (`2d` and `2d@v`) are the same cuts measured twice in
this run; their slowest ranks differ by {100 * noise[len(noise) // 2]:.1f}% at the median, {100 * noise[int(0.9 * len(noise))]:.1f}%
at the 90th percentile and {100 * noise[-1]:.1f}% at most ({len(noise)} pairs): a reduction measured once is that uncertain.

The time model's fit on the same run (every non-empty module of the six methods; least squares on the relative
error), and how far the compiled constants (`calibrated_time_model()`, fitted on earlier runs) predict it:

{fit_md}

![balanced](balanced_slowest.png)
`balanced_slowest.png`: MEASURED.

"""
    return md, {"extension": ext_data, "time_model_fit": fit_data, "same_cuts_noise": noise,
                "extension_against_axis_v": axis_data}


def write_extension(balanced: dict, command: str) -> None:
    """--extension-only: results/scaling/extension.md (+ .json) and balanced_slowest.png from the balanced run alone."""
    bres = Results(balanced, [])
    OUT.mkdir(parents=True, exist_ok=True)
    md, summary = extension_section(balanced, bres)
    plot_balanced(bres)
    head = (f"# The work-balanced extension (issue 11), from its own run\n\nRegenerated by `{command}` from "
            f"`var/scaling/bench_balanced.json` alone (the rest of the report, README.md here, by the full command).\n\n")
    md = md.replace("## Extension: work-balanced", "## Work-balanced", 1).replace("not the main one above", "not the main bench")
    (OUT / "extension.md").write_text(head + md)
    (OUT / "extension.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    print(f"wrote {OUT / 'extension.md'}")


def write_report(bench: dict, net_data: dict, balanced: dict) -> None:
    nets = networks(net_data)
    res = Results(without_methods(bench, BALANCED), nets)
    bres = Results(balanced, nets)
    scale = sp2_scale(res)
    OUT.mkdir(parents=True, exist_ok=True)
    claims_md, claims_data = claims(res, nets, scale)
    ext_section, ext_summary = extension_section(balanced, bres)
    plots(res, net_data, scale, bres)
    st = bench["settings"]
    sample_rows = []
    for s in SAMPLES:
        j = json.loads((REPO / "var" / "paper_data" / f"{s}.json").read_text())
        sample_rows.append([s, "x".join(map(str, j["dims"])), res.samples[s]["preset"],
                            f"{100 * res.samples[s]['nontransparent_fraction']:.1f}%", j["provenance"]["operation"]])
    fr = net_data["frames"]
    meas_rows = []
    for where in ("one-host", "two-host"):
        for p, v in sorted(fr[where].items(), key=lambda kv: int(kv[0])):
            P = int(p)
            net = "loopback-shm" if where == "one-host" else "veth"
            m = res.frame(TWO_HOST_SAMPLE, "1d", P, net)
            meas_rows.append([where, P, f"{min(v):.3f}", f"{statistics.median(v):.3f}", f"{max(v):.3f}",
                              f"{m['total']:.3f} ({net})", f"{min(v) / m['total']:.2f}",
                              f"{statistics.median(v) / m['total']:.2f}"])
    launch = REPO / "results" / "multihost" / "link.json"  # the two-host pool's own measurement (scripts/two_hosts.py)
    if launch.exists():
        lj = json.loads(launch.read_text())
        sample = {"cthead": "head_medium"}.get(lj.get("dataset"), lj.get("dataset"))
        # Only frames classified as the model's sample compare with it (link.json before 2026-12-24 has no
        # transfer_function: its frames were linear-grey, every voxel composited, against a ct-bone sample).
        same_tf = sample in res.samples and lj.get("transfer_function") == res.samples[sample]["preset"]
        for cond, c in lj["conditions"].items():
            # The model at the link's rate: veth's T_s, and T_p = 8 / rate when tbf makes the link slower.
            net = "loopback-shm" if cond == "one host" else link_network(res, cond)  # two_hosts.ONE_HOST
            m = res.frame(sample, lj.get("method", "1d"), int(lj["ranks"]), net) if same_tf else None
            lo = sum(c[k]["min"] for k in ("render", "warp", "composite"))
            med = sum(c[k]["median"] for k in ("render", "warp", "composite"))
            meas_rows.append([f"results/multihost/link.json: {cond}, {lj['dataset']} "
                              f"{lj.get('transfer_function', 'linear-grey')}", lj["ranks"], f"{lo:.3f}",
                              f"{med:.3f}", "-", f"{m['total']:.3f} ({net}, {sample})" if m else "-",
                              f"{lo / m['total']:.2f}" if m else "-", f"{med / m['total']:.2f}" if m else "-"])
    traffic_rows = []
    for method in MAIN_METHODS:
        row = [method]
        for P in (2, 8, 16, 32, 64):
            b, m = res.traffic("head_large", method, P)
            row.append(f"{b / 1e3:.0f} kB / {m:.0f}")
        traffic_rows.append(row)
    md = f"""# The paper reproduced: Lin, Yang & Chung's Tables 2-5 and Figs. 10-11 (issue 11)

Regenerated by `.venv/bin/python scripts/scaling_report.py` (method: [docs/scaling.md](../../docs/scaling.md)).
**Measured** on this shared 2-core machine: every rank's module render (thread CPU time, the binary pinned to one core,
median of {st['repeats']} interleaved rounds), the exact compositing traffic (bytes and messages per rank, every
message traced) and the compute between messages, the ping-pongs, and the swrender frames below. **Modelled**: the
compositing time (the traced messages replayed with T_s + b T_p per message, one port each way per rank) and so every
T_composite and T_total. Image 256x256, ERT {st['ert']:.2f}, residency `{st['residency']}` (each rank renders from its own
module's encoding, the paper's distributed memory), views (azimuth, elevation) {st['views']} (times are their mean),
compositing strategy `automatic` (slice: binary swap, volume: over + gather, sheared/1D: merge, 2D: over down each
column, then merge), 8-bit final pixels. Times in ms. Main tables use the **{PRIMARY}** network.

## Samples (scripts/paper_data.py)

{md_table(["sample", "dims", "preset", "non-transparent", "made by"], sample_rows)}

## Networks

{table_networks(nets, scale)}

The SP2 figures come from the paper itself (its measured T_composite, Tables 2-3, read through its Eq. 10); nothing
else here is from the paper. Ping-pong points: `var/scaling/pingpong_*.json`. The veth link carried
{net_data['veth_bytes_crossed'] / 1e6:.1f} MB during the runs; namespaces left after the run: {net_data['namespaces_left'] or 'none'}.

## Table 2 analogue: 1D total time, small samples, P = 10..15 ({PRIMARY})

{table_1d(res, ["brain_small", "head_small"], list(range(10, 16)), PRIMARY)}

## Table 3 analogue: 1D total time, large samples, P = 14..19 ({PRIMARY})

{table_1d(res, ["brain_large", "head_medium", "head_large", "engine"], list(range(14, 20)), PRIMARY)}

The same on the paper's network and pace (sp2-paced: SP2 network, compute x{scale:.1f}):

{table_1d_scaled(res, ["brain_large", "head_large"], list(range(14, 20)), scale)}

## Table 4 analogue: 1D and 2D grids at P = 32 ({PRIMARY}; bold: the shortest 2D total)

{table_grids(res, ["brain_small", "head_large"], 32, PRIMARY)}

## Table 5 analogue: 1D and 2D grids at P = 16 ({PRIMARY})

{table_grids(res, ["brain_small", "head_large"], 16, PRIMARY)}

## Figs. 10 and 11 analogues

![Fig. 10](fig10_head_large.png)
`fig10_head_large.png`: (a) MEASURED, (b) MODELLED.

![Fig. 11](fig11_total.png)
`fig11_total.png`: MODELLED totals from measured work.

Compositing traffic of the whole frame (head_large, mean of the views; payload bytes / messages, every rank's sends,
exact):

{md_table(["method", "P = 2", "P = 8", "P = 16", "P = 32", "P = 64"], traffic_rows)}

## The paper's claims, checked

{claims_md}

{ext_section}
## Measured frames on the model's curve

`swrender --method 1d` under mpirun on {TWO_HOST_SAMPLE}, 15 frames at 3-degree steps from azimuth 33, elevation 15
(next to the model's first view; the model is the mean of all its views), frames 41-55 of an orbit begun 120 degrees
earlier, so that the pool has encoded every axis (the frames after a classification encode the other two axes a part
at a time, which the model does not count), time = the reply's render + warp + composite, each the
slowest rank's wall time (the request's end-to-end `total` on this loaded machine is mostly the idle ranks' wake-up).
Two hosts: P/2 ranks in each namespace, Open MPI over TCP on the veth pair. The pool renders from the replicated
residency and runs the whole engine (classification check, plan, reply), the model only module render + compositing.

{md_table(["where", "P", "fastest", "median", "slowest", "model", "fastest / model", "median / model"], meas_rows)}

The `results/multihost/link.json` rows are the two-host pool's own measurement through the service
(scripts/two_hosts.py, its own views; "fastest" and "median" there are sums of the per-stage minima and medians),
each against the model at its link's rate: unshaped on the veth's ping-pong figures, the tc tbf rows on the veth's
T_s with T_p = 8 / rate (0.8 ns/byte at 10 GbE, 8 ns/byte at 1 GbE; the kernel has no netem, so no added latency).
Load average during the run: {net_data.get('loadavg', '?')} on 2 cores. The fastest frame is the least disturbed one;
at P = 4 the four ranks share two cores, which the model (four processors) does not.

![model vs measured](model_vs_measured.png)
"""
    (OUT / "README.md").write_text(md)
    summary = {"settings": st, "networks": [n.__dict__ for n in nets], "sp2_compute_scale": scale,
               "claims": claims_data, **ext_summary, "frames": fr,
               "veth_bytes_crossed": net_data["veth_bytes_crossed"],
               "totals": {s: {m: {P: res.frame(s, m, P) for P in res.ranks(s, m)} for m in MAIN_METHODS}
                          for s in SAMPLES}}
    (OUT / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    print(f"wrote {OUT / 'README.md'}")


def table_1d_scaled(res: Results, samples: list[str], ps: list[int], scale: float) -> str:
    rows = []
    for s in samples:
        fr = [res.frame(s, "1d", P, "sp2", None, scale) for P in ps]
        rows.append([s, "T_shear-warp"] + [f"{f['render']:.1f}" for f in fr])
        rows.append(["", "T_composite"] + [f"{f['composite']:.3f}" for f in fr])
        rows.append(["", "**T_total**"] + [f"**{f['total']:.1f}**" for f in fr])
    return md_table(["sample (sp2-paced)", "P"] + [str(P) for P in ps], rows)


def run_balanced(binary: Path, core: str, out: Path) -> None:
    with open(VAR / "bench_balanced.log", "w") as log:
        subprocess.run(["taskset", "-c", core, str(binary / "bench_scaling"), *BALANCED_ARGS, "--json", str(out)],
                       check=True, stdout=log, stderr=subprocess.STDOUT)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build", type=Path, default=REPO / "build", help="build folder (its bin/ holds the binaries)")
    ap.add_argument("--skip-bench", action="store_true", help="reuse var/scaling/bench_scaling.json")
    ap.add_argument("--skip-network", action="store_true", help="reuse var/scaling/network.json")
    ap.add_argument("--skip-balanced", action="store_true", help="reuse var/scaling/bench_balanced.json")
    ap.add_argument("--core", default="1", help="core bench_scaling is pinned to (taskset -c)")
    ap.add_argument("--extension-only", action="store_true",
                    help="only the balanced extension: runs its bench (unless --skip-balanced) and writes "
                         "results/scaling/extension.{md,json} and balanced_slowest.png; needs no main bench")
    a = ap.parse_args(argv)
    binary = a.build / "bin"
    for b in ("bench_scaling", "pingpong", "swrender"):
        if not (binary / b).exists():
            sys.exit(f"scaling_report: {binary / b} is missing: cmake --build {a.build} --target {b}")
    paper_data.main([])
    VAR.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    balanced_json = VAR / "bench_balanced.json"
    if a.extension_only:
        if not a.skip_balanced:
            run_balanced(binary, a.core, balanced_json)
        write_extension(json.loads(balanced_json.read_text()), "scripts/scaling_report.py --extension-only" +
                        (" --skip-balanced" if a.skip_balanced else ""))
        print(f"scaling_report: {time.time() - t0:.0f} s")
        return 0
    net_data = json.loads((VAR / "network.json").read_text()) if a.skip_network else network_step(binary)
    bench_json = VAR / "bench_scaling.json"
    if not a.skip_bench:
        with open(VAR / "bench_scaling.log", "w") as log:
            subprocess.run(["taskset", "-c", a.core, str(binary / "bench_scaling"), *BENCH_ARGS, "--json",
                            str(bench_json)], check=True, stdout=log, stderr=subprocess.STDOUT)
    if not a.skip_balanced:
        run_balanced(binary, a.core, balanced_json)
    write_report(json.loads(bench_json.read_text()), net_data, json.loads(balanced_json.read_text()))
    print(f"scaling_report: {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
