# conftest.py (e2e): the real service (`python -m app`) with the real supervisor and a 2-rank pool on data/.
#
# Module-scoped: each test module starts the service (and so the pool) once. Skipped while
# build/bin/swpool has not been built.
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from app.supervisor import alive, descendants, is_swpool, terminate
from tests.conftest import DATA, REPO

# The binaries under test: build/bin (SHEARWATER_SWPOOL points elsewhere, e.g. another build folder;
# swrender is taken from beside it so the CLI and the pool are the same build).
SWPOOL = Path(os.environ.get("SHEARWATER_SWPOOL") or REPO / "build/bin/swpool").resolve()
SWRENDER = SWPOOL.parent / "swrender"
RANKS = 2
START_TIMEOUT_S = 60


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Service:
    url: str
    proc: subprocess.Popen
    upload_dir: Path
    endpoint: str
    log: Path

    def http(self, timeout: float = 30.0) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=timeout)

    def health(self) -> dict:
        return httpx.get(self.url + "health", timeout=10).json()

    def wait_up(self, timeout: float = START_TIMEOUT_S, newer_than: int = 0) -> dict:
        """Waits until /health is ok with a pool generation above `newer_than`."""
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"the server exited:\n{self.log_tail()}"
            try:
                r = httpx.get(self.url + "health", timeout=5)
                last = r.json()
                if r.status_code == 200 and last["pool"]["generation"] > newer_than:
                    return last
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise AssertionError(f"the service did not come up: {last}\n{self.log_tail()}")

    def rank_pids(self) -> list[int]:
        pid = self.health()["pool"]["pid"]
        return [p for p in descendants(pid) if is_swpool(p)] if pid else []

    def log_tail(self, n: int = 40) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


def start_service(tmp: Path, **env_extra) -> Service:
    port = free_port()
    upload_dir = tmp / "uploads"
    endpoint = f"ipc:///tmp/shearwater-e2e-{os.getpid()}-{port}.sock"
    env = dict(os.environ)
    env.update({
        "PYTHONPATH": str(REPO / "server"),
        "SHEARWATER_PORT": str(port),
        "SHEARWATER_RANKS": str(RANKS),
        "SHEARWATER_DATA_DIRS": json.dumps([str(DATA)]),
        "SHEARWATER_UPLOAD_DIR": str(upload_dir),
        "SHEARWATER_POOL_ENDPOINT": endpoint,
        "SHEARWATER_SWPOOL": str(SWPOOL),
        "SHEARWATER_RENDER_TIMEOUT_S": "5",
        "SHEARWATER_HEARTBEAT_INTERVAL_S": "0.5",
        "SHEARWATER_HEARTBEAT_TIMEOUT_S": "2",
        "SHEARWATER_RESTART_BACKOFF_MAX_S": "1",
        "SHEARWATER_MAX_UPLOAD_BYTES": str(4 * 1024 * 1024),
        "SHEARWATER_LOG_LEVEL": "info",
    })
    env.update({k: str(v) for k, v in env_extra.items() if v is not None})
    for k in [k for k, v in env_extra.items() if v is None]:  # None: the server's own default
        env.pop(k, None)
    log = tmp / "service.log"
    proc = subprocess.Popen([sys.executable, "-m", "app"], cwd=REPO, env=env, stdout=open(log, "wb"),
                            stderr=subprocess.STDOUT, start_new_session=True)
    service = Service(url=f"http://127.0.0.1:{port}/", proc=proc, upload_dir=upload_dir, endpoint=endpoint, log=log)
    try:
        service.wait_up()
    except BaseException:
        stop_service(service)
        raise
    return service


def stop_service(service: Service) -> None:
    pool_pid = None
    ranks: list[int] = []
    try:
        pool_pid = service.health()["pool"]["pid"]
        ranks = descendants(pool_pid) if pool_pid else []
    except Exception:  # noqa: BLE001 - the server may be down already
        pass
    for pid in ranks:  # a test may have stopped them (SIGSTOP)
        try:
            os.kill(pid, signal.SIGCONT)
        except OSError:
            pass
    if not terminate(service.proc, 20):
        raise AssertionError(f"the server did not stop on SIGTERM:\n{service.log_tail()}")
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(alive(p) for p in ranks + ([pool_pid] if pool_pid else [])):
        time.sleep(0.1)
    left = [p for p in ranks + ([pool_pid] if pool_pid else []) if alive(p)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"the pool outlived the server: {left}"


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    svc = start_service(tmp_path_factory.mktemp("e2e"))
    yield svc
    stop_service(svc)
