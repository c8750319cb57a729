# test_instances.py (issue 10): instances with their own pools, Open MPI on loopback only, heartbeats during a long
# render, and nothing left behind after a clean stop or an unclean death. The real service and the real pool.
from __future__ import annotations

import ipaddress
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from app.core.settings import Settings
from app.pool_instance import PoolInstance
from app.supervisor import descendants, is_swpool
from tests.conftest import DATA, REPO
from tests.e2e.conftest import SWPOOL, free_port, start_service, stop_service

DEFAULT_ENDPOINT = {"SHEARWATER_POOL_ENDPOINT": None}  # the server's own: runtime_dir/pool.sock, keyed by port


def port_of(service) -> int:
    return int(service.url.rstrip("/").rsplit(":", 1)[1])


def instance_of(service) -> PoolInstance:
    """The folders and files the service's pool uses, computed as the server does (same environment)."""
    return PoolInstance(Settings(port=port_of(service), data_dirs=[DATA]))


def pool_pids(service) -> list[int]:
    pid = service.health()["pool"]["pid"]
    assert pid, service.health()
    return [pid, *descendants(pid)]


def render(service, timeout=60.0, **fields) -> httpx.Response:
    body = {"dataset": "cthead", "width": 64, "height": 64, "format": "png", **fields}
    return httpx.post(service.url + "render", json=body, timeout=timeout)


def entries(folder: Path) -> list[str]:
    """Paths under `folder`, two levels deep (Open MPI's session folder: ompi.HOST.UID/pid.MPIRUN_PID)."""
    if not folder.is_dir():
        return []
    return sorted(str(p.relative_to(folder)) for p in [*folder.glob("*"), *folder.glob("*/*")])


@pytest.fixture(scope="module", autouse=True)
def _binary():
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")


def test_two_servers_get_two_pools_and_a_taken_endpoint_is_refused(tmp_path):
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
    a = start_service(tmp_path / "a", **DEFAULT_ENDPOINT)
    b = None
    try:
        b = start_service(tmp_path / "b", **DEFAULT_ENDPOINT)
        ia, ib = instance_of(a), instance_of(b)
        assert ia.socket != ib.socket and ia.socket.is_socket() and ib.socket.is_socket()
        assert a.health()["pool"]["pid"] != b.health()["pool"]["pid"]
        assert a.health()["pool"]["endpoint"] == "ipc://pool.sock"  # the name only: no folders in a body
        # A third server told to use a's endpoint refuses to start, naming the owner, and binds no port.
        port = free_port()
        env = {**os.environ, "PYTHONPATH": str(REPO / "server"), "SHEARWATER_PORT": str(port),
               "SHEARWATER_POOL_ENDPOINT": f"ipc://{ia.socket}", "SHEARWATER_SWPOOL": str(SWPOOL),
               "SHEARWATER_DATA_DIRS": f'["{DATA}"]', "SHEARWATER_UPLOAD_DIR": str(tmp_path / "c")}
        refused = subprocess.run([sys.executable, "-m", "app"], cwd=REPO, env=env, capture_output=True, text=True,
                                 timeout=60)
        assert refused.returncode == 2 and "Traceback" not in refused.stderr, refused.stderr  # one clear line
        assert f"belongs to a running server (pid {a.proc.pid}, port {port_of(a)})" in refused.stderr, refused.stderr
        assert render(a).status_code == 200  # a's pool was not touched
        # Stopping b leaves a serving, and b leaves nothing behind.
        stop_service(b)
        b = None
        assert not ib.runtime_dir.exists() and not ib.shm_dir.exists() and not ib.lock.exists()
        assert render(a).status_code == 200 and a.health()["status"] == "ok"
    finally:
        if b is not None:
            stop_service(b)
        stop_service(a)
    assert not ia.runtime_dir.exists() and not ia.shm_dir.exists(), "a clean stop leaves nothing"


def listening_sockets(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket `pid` listens on, read in its own network namespace."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = []
    for table, width in (("tcp", 8), ("tcp6", 32)):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            cols = line.split()
            local, state, inode = cols[1], cols[3], cols[9]
            if state != "0A" or inode not in inodes:  # 0A: LISTEN
                continue
            hex_addr, hex_port = local.split(":")
            raw = bytes.fromhex(hex_addr)
            # /proc prints each 32-bit word in host (little-endian) order
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            found.append((str(ipaddress.ip_address(raw)), int(hex_port, 16)))
    return found


def interfaces(pid: int) -> list[str]:
    return [line.split(":")[0].strip() for line in Path(f"/proc/{pid}/net/dev").read_text().splitlines()[2:]]


def test_the_pool_listens_on_loopback_only(tmp_path):
    service = start_service(tmp_path, **DEFAULT_ENDPOINT)
    try:
        pids = pool_pids(service)
        assert any(is_swpool(p) for p in pids)
        reachable = []  # listeners another host could reach
        for pid in pids:
            lo_only = interfaces(pid) == ["lo"]  # a network namespace of its own: loopback is all there is
            for address, port in listening_sockets(pid):
                if not (ipaddress.ip_address(address).is_loopback or lo_only):
                    reachable.append((pid, address, port))
        assert not reachable, f"pool processes listen beyond loopback: {reachable}"
        # And as `ss -ltnp` on the host sees it: no pool process at all on a non-loopback address.
        out = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            cols = line.split()
            local = cols[3].rsplit(":", 1)[0].strip("[]")
            if any(f"pid={p}," in line for p in pids):
                assert local != "*" and ipaddress.ip_address(local.split("%")[0]).is_loopback, line
        if os.geteuid() == 0:  # CI: the pool has a network namespace of its own
            assert os.readlink(f"/proc/{pids[0]}/ns/net") != os.readlink("/proc/self/ns/net")
        assert render(service).status_code == 200
    finally:
        stop_service(service)


def test_heartbeats_go_on_during_a_long_render_and_a_stopped_pool_is_reported(tmp_path):
    timeout_s = 0.6
    service = start_service(tmp_path, SHEARWATER_HEARTBEAT_INTERVAL_S="0.15", SHEARWATER_HEARTBEAT_TIMEOUT_S=str(timeout_s),
                            SHEARWATER_RENDER_TIMEOUT_S="120", SHEARWATER_REQUEST_TIMEOUT_S="150")
    try:
        assert render(service).status_code == 200  # loaded and classified: what follows is the render itself
        polls: list[tuple[float, int, str]] = []
        done = threading.Event()

        def poll():
            with httpx.Client(timeout=10) as client:
                while not done.is_set():
                    r = client.get(service.url + "health")
                    polls.append((time.monotonic(), r.status_code, r.json()["status"]))
                    time.sleep(0.1)

        poller = threading.Thread(target=poll)
        t0 = time.monotonic()
        poller.start()
        try:  # long on purpose: the largest image, magnified, every sample (no early termination), slices
            # interpolated along CThead's coarse axis, PNG-encoded (without the interpolated slices the
            # render took 1.5 s on the CI host by 2026-12-24, under the 2 s this test needs)
            r = render(service, timeout=150, width=8192, height=8192, view={"zoom": 4.0},
                       quality={"ert": 1.0, "min_opacity": 0, "mode": "still", "slice_samples": 2})
        finally:
            done.set()
            poller.join()
        took = time.monotonic() - t0
        assert r.status_code == 200, r.text
        assert took > 2 * timeout_s, f"the render took {took:.1f} s: not long enough to show anything"
        during = [p for p in polls if p[0] < t0 + took]
        assert len(during) >= 5 and all(code == 200 and status == "ok" for _, code, status in during), during
        # Every pool process stopped: /health says so within the timeout (plus one heartbeat period and a poll).
        pids = pool_pids(service)
        for pid in pids:
            os.kill(pid, signal.SIGSTOP)
        stopped = time.monotonic()
        try:
            while time.monotonic() - stopped < timeout_s + 3:
                h = httpx.get(service.url + "health", timeout=5)
                if h.status_code == 503:
                    break
                time.sleep(0.05)
            noticed = time.monotonic() - stopped
            assert h.status_code == 503 and h.json()["status"] in ("unresponsive", "starting"), h.text
            assert noticed < timeout_s + 0.15 + 0.5, f"noticed after {noticed:.2f} s"
        finally:
            for pid in pids:
                try:
                    os.kill(pid, signal.SIGCONT)
                except OSError:
                    pass
    finally:
        stop_service(service)


@pytest.mark.parametrize("victim", ["mpirun", "rank 0"])
def test_nothing_is_left_after_an_unclean_death(tmp_path, victim):
    started = time.time()
    service = start_service(tmp_path, **DEFAULT_ENDPOINT)
    inst = instance_of(service)
    try:
        first = service.health()["pool"]
        before = (entries(inst.mpi_dir), entries(inst.shm_dir))
        assert before[0] and before[1], "Open MPI's session folder and segments are where the instance removes them"
        pids = pool_pids(service)
        ranks = [p for p in pids if is_swpool(p)]
        target = pids[0] if victim == "mpirun" else min(ranks)  # rank 0 was started first
        os.kill(target, signal.SIGKILL)
        service.wait_up(newer_than=first["generation"])
        assert render(service).status_code == 200
        # The dead pool's session folder, segments and socket were removed: only the new pool's are there.
        after = (entries(inst.mpi_dir), entries(inst.shm_dir))
        assert not any(e.endswith(f"/pid.{pids[0]}") for e in after[0]), (before, after)  # its session folder
        assert len(after[1]) == len(before[1]) and set(after[1]).isdisjoint(before[1]), (before, after)  # segments
        assert not [p for p in Path("/tmp").glob("shearwater-wake-*") if p.stat().st_mtime >= started]
    finally:
        stop_service(service)
    assert not inst.runtime_dir.exists() and not inst.shm_dir.exists() and not inst.lock.exists()
