# two_hosts.py: the pool across two hosts made on this machine (issue 11), as root.
#
#   .venv/bin/python scripts/two_hosts.py [--ranks 2] [--frames 8]         (bash scripts/two_hosts.sh runs this)
#   .venv/bin/python scripts/two_hosts.py --measure-link [--rounds 3]      -> results/multihost/link.{md,json}
#
# Two network namespaces, swhostA (10.251.0.1) and swhostB (10.251.0.2), joined by a veth pair, each with its
# own host name (a UTS namespace), stand in for two hosts. The service runs on A; its pool is started through
# the server from a hostfile that lists B first, so rank 0 runs on B and the server reaches it over TCP across
# the link with CURVE (keys made at start-up), and Open MPI's transports use only 10.251.0.0/24. Open MPI's
# launch agent (plm_rsh_agent) enters the namespace of the address it is given instead of using ssh. Then an
# orbit is rendered with each merge method (sheared, 1d, 1d-balanced, 2d with Pv = 1) and compared byte for byte
# with the same orbit from a single-host pool of as many ranks. Everything (server, pool, namespaces) is torn
# down in `finally`, even when something fails. Traffic goes only to loopback and to the namespaces' addresses.
#
# The last line: `two hosts: R ranks on H hosts, B bytes crossed the link, images equal: yes` (or `no`).
from __future__ import annotations

import argparse
import base64
import concurrent.futures
import ctypes
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "server"))

from app.supervisor import alive, descendants, is_swpool, terminate  # noqa: E402

SUBNET = "10.251.0"                                  # engineer "paper" uses 10.253.x: never the same
HOSTS = {"swhostA": f"{SUBNET}.1", "swhostB": f"{SUBNET}.2"}  # namespace (and host name) -> its address
VETH = {"swhostA": "swva", "swhostB": "swvb"}        # each namespace's end of the pair
SERVER_HOST = "swhostA"                              # where the service (and mpirun) runs
RANK0_HOST = "swhostB"                               # listed first in the hostfile: rank 0 runs there
METHODS = [("sheared", None), ("1d", None), ("1d-balanced", None), ("2d", "Pv=1")]
SWPOOL = Path(os.environ.get("SHEARWATER_SWPOOL") or REPO / "build/bin/swpool").resolve()
CLONE_NEWNET = 0x40000000
# The link measurement's classification: the scaling model's cthead sample (head_medium) is classified with
# ct-bone, and scripts/scaling_report.py sets these frames beside it. Until 2026-12-24 they were linear-grey (every
# voxel composited: a render stage of about 9 ms at P = 2 on one host as on two), read as 4.1-5.0x the model.
LINK_TRANSFER_FUNCTION = "ct-bone"
ONE_HOST = "one host"  # the link measurement's baseline: the same frames from a pool on one host, no link
LINK_RATES = {"unshaped": None, "10GbE": "10gbit", "1GbE": "1gbit"}  # tc tbf rates
RATE_BITS_PER_S = {"10gbit": 10e9, "1gbit": 1e9}
RESULTS = REPO / "results/multihost"


def run(*cmd: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, check=check)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- Namespaces ------------------------------------------------------------------------------------------
def make_hosts() -> None:
    """The two namespaces and the veth pair between them (any leftover of an earlier run is removed first)."""
    remove_hosts()
    a, b = HOSTS
    run("ip", "link", "add", VETH[a], "type", "veth", "peer", "name", VETH[b])
    for ns, addr in HOSTS.items():
        run("ip", "netns", "add", ns)
        run("ip", "link", "set", VETH[ns], "netns", ns)
        run("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", VETH[ns])
        run("ip", "-n", ns, "link", "set", VETH[ns], "up")
        run("ip", "-n", ns, "link", "set", "lo", "up")


def namespace_pids(ns: str) -> list[int]:
    out = run("ip", "netns", "pids", ns, check=False).stdout
    return [int(p) for p in out.split()]


def remove_hosts() -> None:
    """Kills whatever still runs in the namespaces, then deletes them (the veth pair goes with them)."""
    for ns in HOSTS:
        if ns not in run("ip", "netns", "list", check=False).stdout.split():
            continue
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for pid in namespace_pids(ns):
                try:
                    os.kill(pid, sig)
                except OSError:
                    pass
            deadline = time.monotonic() + 3
            while namespace_pids(ns) and time.monotonic() < deadline:
                time.sleep(0.1)
        run("ip", "netns", "del", ns, check=False)
    run("ip", "link", "del", VETH[SERVER_HOST], check=False)


def link_bytes() -> int:
    """Bytes sent by both ends of the veth pair so far (both directions of the link)."""
    total = 0
    for ns, dev in VETH.items():
        stats = json.loads(run("ip", "-n", ns, "-j", "-s", "link", "show", "dev", dev).stdout)[0]["stats64"]
        total += stats["tx"]["bytes"]
    return total


def shape_link(rate: str | None) -> None:
    """tc tbf on both ends of the veth pair at `rate` (None: no shaping). This kernel has no netem."""
    for ns, dev in VETH.items():
        run("ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root", check=False)
        if rate is not None:
            # burst: at least rate * 1 ms (tbf needs rate / HZ bytes); latency bounds the queue
            burst = "1250kb" if rate.startswith("10") else "125kb"
            run("ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "tbf", "rate", rate,
                "burst", burst, "latency", "50ms")


def write_launch_files(folder: Path, ranks: int) -> tuple[Path, Path, Path]:
    """The launch agent (host address -> its namespace, with that host's name), the hostfile, and a rankfile that
    deals the ranks out in turn starting on RANK0_HOST (Open MPI would otherwise start with mpirun's own host)."""
    agent = folder / "netns_agent.sh"
    cases = "\n".join(f"  {addr}) ns={ns} ;;" for ns, addr in HOSTS.items())
    agent.write_text(f"""#!/bin/sh
# Open MPI's launch agent (plm_rsh_agent) for the two namespaces: `agent HOST command...` runs the command in
# HOST's namespace under HOST's own host name, where ssh would run it on HOST.
host="$1"; shift
case "$host" in
{cases}
  *) echo "netns_agent: unknown host $host" >&2; exit 1 ;;
esac
exec ip netns exec "$ns" unshare --uts sh -c "hostname $ns && exec $*"
""")
    agent.chmod(0o755)
    hostfile = folder / "hostfile"
    order = [RANK0_HOST] + [ns for ns in HOSTS if ns != RANK0_HOST]
    slots = -(-ranks // len(order))
    hostfile.write_text("".join(f"{HOSTS[ns]} slots={slots}\n" for ns in order))
    # The "hosts" share this machine's cores: slot k of every host would be the same core (with
    # slot q // hosts, ranks 0 and 1 both ran on core 0 and a busy-polling pair turned a 4 us
    # ping-pong into 1-20 ms), so host h's k-th rank takes core (k + h) mod cores: distinct cores
    # within a host, spread across them.
    cores = os.cpu_count() or 1
    rankfile = folder / "rankfile"
    rankfile.write_text("".join(f"rank {q}={HOSTS[order[q % len(order)]]} slot={(q // len(order) + q % len(order)) % cores}\n"
                                for q in range(ranks)))
    return agent, hostfile, rankfile


# --- Services ----------------------------------------------------------------------------------------------
def enter_netns(ns: str) -> None:
    """Moves the calling thread (only it) into namespace `ns`: the sockets it opens are A's."""
    fd = os.open(f"/var/run/netns/{ns}", os.O_RDONLY)
    try:
        if ctypes.CDLL(None, use_errno=True).setns(fd, CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns into {ns}")
    finally:
        os.close(fd)


@dataclass
class Service:
    """One server (python -m app) and the thread its HTTP requests go through (in its namespace)."""

    proc: subprocess.Popen
    url: str
    log: Path
    netns: str | None
    executor: concurrent.futures.ThreadPoolExecutor = field(repr=False)
    client: httpx.Client | None = None

    def call(self, method: str, path: str, **kw) -> httpx.Response:
        def go():
            if self.client is None:
                self.client = httpx.Client(base_url=self.url, timeout=60)
            return self.client.request(method, path, **kw)
        return self.executor.submit(go).result()

    def log_tail(self, n: int = 30) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def wait_up(self, timeout: float = 90) -> dict:
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited ({self.proc.returncode}):\n{self.log_tail()}")
            try:
                r = self.call("GET", "/health")
                last = r.json()
                if r.status_code == 200:
                    return last
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"the service did not come up: {last}\n{self.log_tail()}")

    def stop(self) -> None:
        pid = None
        try:
            pid = self.call("GET", "/health", timeout=5).json()["pool"]["pid"]
        except Exception:  # noqa: BLE001 - the server may be gone already
            pass
        ranks = descendants(pid) if pid else []
        if self.proc.poll() is None:
            terminate(self.proc, 20)
        for p in ranks:
            if alive(p):
                os.kill(p, signal.SIGKILL)
        if self.client is not None:
            self.executor.submit(self.client.close).result()
        self.executor.shutdown()


def start_service(workdir: Path, ranks: int, two_hosts: bool, data_dir: Path) -> Service:
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(REPO / "server"), "SHEARWATER_PORT": str(port),
           "SHEARWATER_RANKS": str(ranks), "SHEARWATER_SWPOOL": str(SWPOOL),
           "SHEARWATER_DATA_DIRS": json.dumps([str(data_dir)]), "SHEARWATER_UPLOAD_DIR": str(workdir / "uploads"),
           "SHEARWATER_RUNTIME_DIR": str(workdir / f"run-{port}"), "SHEARWATER_RESIDENCY": "replicated",
           "SHEARWATER_STARTUP_TIMEOUT_S": "60", "SHEARWATER_LOG_LEVEL": "info",
           "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
    cmd = [sys.executable, "-m", "app"]
    if two_hosts:
        agent, hostfile, rankfile = write_launch_files(workdir, ranks)
        pool_port = free_port()
        env.update({"SHEARWATER_HOSTFILE": str(hostfile), "SHEARWATER_MPI_INTERFACE": f"{SUBNET}.0/24",
                    "SHEARWATER_POOL_ENDPOINT": f"tcp://{HOSTS[RANK0_HOST]}:{pool_port}",
                    "SHEARWATER_POOL_BIND_ENDPOINT": f"tcp://{HOSTS[RANK0_HOST]}:{pool_port}",
                    "SHEARWATER_MPIRUN_ARGS": json.dumps(["--mca", "pml", "ob1", "--mca", "plm_rsh_agent", str(agent),
                                                          "--rankfile", str(rankfile)])})
        cmd = ["ip", "netns", "exec", SERVER_HOST, "unshare", "--uts", "sh", "-c",
               f'hostname {SERVER_HOST} && exec "$@"', "sh", *cmd]
    log = workdir / f"service-{'two' if two_hosts else 'one'}-host.log"
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            start_new_session=True)
    netns = SERVER_HOST if two_hosts else None
    executor = concurrent.futures.ThreadPoolExecutor(
        max_workers=1, initializer=enter_netns if netns else None, initargs=(netns,) if netns else ())
    service = Service(proc=proc, url=f"http://127.0.0.1:{port}", log=log, netns=netns, executor=executor)
    try:
        service.wait_up()
    except BaseException:
        service.stop()
        raise
    return service


# --- Frames ------------------------------------------------------------------------------------------------
def orbit(frames: int) -> list[dict]:
    return [{"azimuth": 360.0 * k / frames, "elevation": 20.0} for k in range(frames)]


def render_body(method: str, grid: str | None, ranks: int, view: dict, size: int,
                transfer_function: str | None = None) -> dict:
    """A still, exact render; without `transfer_function` the request's default (linear-grey: every voxel
    composited, so the orbits compare the most compositing traffic)."""
    body = {"dataset": "cthead", "width": size, "height": size, "format": "raw", "method": method, "view": view,
            "quality": {"ert": 1.0, "min_opacity": 0, "mode": "still"}}
    if transfer_function:
        body["transfer_function"] = transfer_function
    if grid == "Pv=1":
        body["grid"] = [1, ranks]
    return body


def render(service: Service, body: dict) -> tuple[bytes, dict]:
    r = service.call("POST", "/render?metadata=true", json=body)
    if r.status_code != 200:
        raise RuntimeError(f"render {body['method']} -> {r.status_code}: {r.text[:300]}")
    out = r.json()
    return base64.b64decode(out["image_base64"]), out["metadata"]


def pool_namespaces(service: Service) -> dict[int, str]:
    """Network namespace of every swpool process of the service's pool (all descend from mpirun)."""
    pid = service.call("GET", "/health").json()["pool"]["pid"]
    return {p: os.readlink(f"/proc/{p}/ns/net") for p in descendants(pid) if is_swpool(p)}


def compare_orbits(ranks: int, frames: int, size: int, data_dir: Path, workdir: Path) -> dict:
    """The orbit on two hosts and on one, every merge method; what the test and the closing line check."""
    two = one = None
    summary: dict = {"ranks": ranks, "frames": frames, "methods": {}, "hosts": [], "namespaces": []}
    try:
        two = start_service(workdir, ranks, True, data_dir)
        summary["namespaces"] = sorted(set(pool_namespaces(two).values()))
        before = link_bytes()
        images_two = {}
        for method, grid in METHODS:
            for k, view in enumerate(orbit(frames)):
                image, meta = render(two, render_body(method, grid, ranks, view, size))
                images_two[(method, k)] = image
                summary["hosts"] = sorted(set(summary["hosts"]) | {r["host"] for r in meta["ranks"]})
        summary["link_bytes"] = link_bytes() - before
        two.stop()
        two = None
        one = start_service(workdir, ranks, False, data_dir)
        for method, grid in METHODS:
            equal = 0
            for k, view in enumerate(orbit(frames)):
                image, _ = render(one, render_body(method, grid, ranks, view, size))
                equal += image == images_two[(method, k)]
            summary["methods"][f"{method}{' ' + grid if grid else ''}"] = {"frames": frames, "equal": equal}
        one.stop()
        one = None
    finally:
        for s in (two, one):
            if s is not None:
                s.stop()
    summary["images_equal"] = all(m["equal"] == m["frames"] for m in summary["methods"].values())
    return summary


# --- Link cost ---------------------------------------------------------------------------------------------
STAGES = ("render", "warp", "composite", "repartition", "encode", "total", "pool")


def measure_link(ranks: int, frames: int, size: int, rounds: int, data_dir: Path, workdir: Path) -> dict:
    """Per-stage medians and bytes per frame across the link, unshaped and at 10 GbE and 1 GbE (tbf), and the same
    frames from a pool of as many ranks on one host (ONE_HOST), all interleaved round by round."""
    conditions = [*LINK_RATES, ONE_HOST]
    samples: dict[str, dict[str, list[float]]] = {c: {s: [] for s in (*STAGES, "round_trip_ms", "link_bytes",
                                                                        "bytes_sent")} for c in conditions}
    services = {"two": start_service(workdir, ranks, True, data_dir)}
    try:
        services["one"] = start_service(workdir, ranks, False, data_dir)
        views = orbit(frames)
        for service in services.values():
            for method, grid in METHODS[:2]:  # warm: encodings for every axis made before timing
                for view in views:
                    render(service, render_body(method, grid, ranks, view, size, LINK_TRANSFER_FUNCTION))
        for _ in range(rounds):
            for cond in conditions:
                service = services["one" if cond == ONE_HOST else "two"]
                shape_link(LINK_RATES.get(cond))
                for view in views:
                    before = link_bytes()
                    t0 = time.perf_counter()
                    _, meta = render(service, render_body("1d", None, ranks, view, size, LINK_TRANSFER_FUNCTION))
                    samples[cond]["round_trip_ms"].append((time.perf_counter() - t0) * 1000)
                    samples[cond]["link_bytes"].append(link_bytes() - before)
                    samples[cond]["bytes_sent"].append(sum(r.get("bytes_sent", 0) for r in meta["ranks"]))
                    for s in STAGES:
                        samples[cond][s].append(meta["timings_ms"].get(s) or 0.0)
        shape_link(None)
    finally:
        for service in services.values():
            service.stop()
    return {"ranks": ranks, "frames_per_orbit": frames, "rounds": rounds, "size": size, "method": "1d",
            "format": "raw", "dataset": "cthead", "transfer_function": LINK_TRANSFER_FUNCTION,
            "conditions": {c: {k: {"median": statistics.median(v), "min": min(v), "max": max(v)}
                               for k, v in d.items()} for c, d in samples.items()}}


def write_link_results(result: dict, command: str) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "link.json").write_text(json.dumps({"command": command, **result}, indent=2) + "\n")
    cols = ("round_trip_ms", "total", "render", "warp", "composite", "encode", "link_bytes", "bytes_sent")
    lines = [f"# What the link costs: {result['ranks']} ranks on two hosts (network namespaces joined by a veth pair)",
             "",
             f"`{command}` on this 2-core machine: cthead {result['size']}x{result['size']} raw, transfer function "
             f"`{result['transfer_function']}`, ERT 1, method 1d, rank 0 "
             f"on the far host (the server reaches it over TCP with CURVE), an orbit of {result['frames_per_orbit']} "
             f"views, {result['rounds']} rounds with the conditions interleaved; medians, with min-max.",
             "Times in ms (`total`: the request in the pool; `round_trip_ms`: POST /render as the client sees it); "
             "`link_bytes`: bytes both ends of the veth sent per frame (compositing, the reply to the server, "
             "Open MPI's and ZeroMQ's framing); `bytes_sent`: what the ranks' compositing sent (the reply's figures).",
             "",
             "`wire_ms`: what the median frame's link bytes take at the shaped rate alone (bytes x 8 / rate), the "
             "least the link can add to a frame.",
             "",
             "| link | " + " | ".join(cols) + " | wire_ms |",
             "|---|" + "---|" * (len(cols) + 1)]
    for cond, d in result["conditions"].items():
        rate = RATE_BITS_PER_S.get(LINK_RATES.get(cond) or "")
        wire = f"{d['link_bytes']['median'] * 8 / rate * 1000:.2f}" if rate else "-"
        cells = []
        for c in cols:
            m = d[c]
            fmt = "{:.0f}" if "bytes" in c else "{:.2f}"
            cells.append(f"{fmt.format(m['median'])} ({fmt.format(m['min'])}-{fmt.format(m['max'])})")
        lines.append(f"| {cond} | " + " | ".join(cells) + f" | {wire} |")
    lines.append("")
    (RESULTS / "link.md").write_text("\n".join(lines))


def main() -> int:
    ap = argparse.ArgumentParser(description="the pool across two hosts made on this machine (as root)")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--frames", type=int, default=8, help="views in the orbit")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--json", type=Path, help="also write the summary here")
    ap.add_argument("--measure-link", action="store_true", help="write results/multihost/link.{md,json}")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if os.geteuid() != 0:
        print("two_hosts: needs root (network namespaces)", file=sys.stderr)
        return 2
    if not SWPOOL.exists():
        print(f"two_hosts: {SWPOOL} is missing (bash scripts/setup.sh builds it)", file=sys.stderr)
        return 2
    data_dir = REPO / "data"
    with tempfile.TemporaryDirectory(prefix="shearwater-two-hosts-") as tmp:
        try:
            make_hosts()
            if args.measure_link:
                command = f"scripts/two_hosts.py --measure-link --ranks {args.ranks} --frames {args.frames} " \
                          f"--size {args.size} --rounds {args.rounds}"
                result = measure_link(args.ranks, args.frames, args.size, args.rounds, data_dir, Path(tmp))
                write_link_results(result, command)
                print((RESULTS / "link.md").read_text())
                return 0
            summary = compare_orbits(args.ranks, args.frames, args.size, data_dir, Path(tmp))
        finally:
            remove_hosts()
    summary["torn_down"] = not any(ns in run("ip", "netns", "list", check=False).stdout.split() for ns in HOSTS)
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))
    for name, m in summary["methods"].items():
        print(f"{name}: {m['equal']}/{m['frames']} frames equal to the single-host pool")
    print(f"ranks ran on {summary['hosts']} in {len(summary['namespaces'])} network namespaces")
    print(f"two hosts: {summary['ranks']} ranks on {len(summary['hosts'])} hosts, {summary['link_bytes']} bytes crossed "
          f"the link, images equal: {'yes' if summary['images_equal'] else 'no'}")
    return 0 if summary["images_equal"] and len(summary["hosts"]) == 2 else 1


if __name__ == "__main__":
    sys.exit(main())
