# test_server_death.py (issue 10, reliability: nothing is left behind): the pool runs in a session of its own, so a
# server killed outright (SIGKILL, the OOM killer) used to leave mpirun and its ranks running for ever, holding their
# memory and socket; the next server on the port started a second pool beside them. Now mpirun is started with a
# parent-death signal (supervisor.dying_with_the_server). The real service and the real pool.
from __future__ import annotations

import os
import shutil
import signal
import time
from pathlib import Path

import pytest

from app.core.settings import Settings
from app.pool_instance import PoolInstance
from app.supervisor import PARENT_DEATH, alive, descendants, dying_with_the_server, is_swpool
from tests.conftest import DATA
from tests.e2e.conftest import SWPOOL, start_service

pytestmark = pytest.mark.e2e


def test_the_death_signal_goes_right_before_mpirun():
    cmd = ["unshare", "--net", "--", "sh", "-c", "ip link set lo up && exec \"$@\"", "sh", "mpirun", "-np", "2", "x"]
    out = dying_with_the_server(cmd, "mpirun")
    assert out[out.index("mpirun") - 3:out.index("mpirun")] == list(PARENT_DEATH) and out[:7] == cmd[:7]
    assert dying_with_the_server(["mpirun", "-np", "1"], "mpirun")[:4] == [*PARENT_DEATH, "mpirun"]


def test_a_killed_server_takes_its_pool_with_it(tmp_path):
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    service = start_service(tmp_path)
    mpirun = service.health()["pool"]["pid"]
    pool = [mpirun, *descendants(mpirun)]
    assert len([p for p in pool if is_swpool(p)]) == 2, pool
    os.kill(service.proc.pid, signal.SIGKILL)
    service.proc.wait(10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(alive(p) for p in pool):
        time.sleep(0.1)
    left = [p for p in pool if alive(p)]
    for pid in left:  # not to leave them to the next test
        os.kill(pid, signal.SIGKILL)
    # What a dead server leaves for the next one on its port to clear (PoolInstance.acquire): cleared here.
    port = int(service.url.rstrip("/").rsplit(":", 1)[1])
    inst = PoolInstance(Settings(port=port, data_dirs=[DATA], pool_endpoint=service.endpoint))
    for folder in (inst.runtime_dir, inst.shm_dir):
        shutil.rmtree(folder, ignore_errors=True)
    Path(service.endpoint.removeprefix("ipc://")).unlink(missing_ok=True)
    assert not left, f"the pool outlived its server: {left}"
