# test_supervisor.py: the supervisor and pool client where no pool is needed: a missing binary, a pool
# process that exits at once, an endpoint nobody serves (timeouts, the stuck rule, closing fails waiters).
# The supervisor against the real pool is tested in tests/e2e/.
from __future__ import annotations

import asyncio
import time

import pytest
import zmq.asyncio

from app.core.metrics import Metrics
from app.core.settings import Settings
from app.pool_client import PoolClient, PoolTimeout, PoolUnavailable, header
from app.progress import ProgressTracker
from app.supervisor import Supervisor, descendants


def settings(tmp_path, **kw) -> Settings:
    values = dict(ranks=1, data_dirs=[tmp_path / "d"], upload_dir=tmp_path / "u",
                  pool_endpoint=f"ipc://{tmp_path}/pool.sock", startup_timeout_s=1.0, restart_backoff_max_s=0.5)
    values.update(kw)
    return Settings(**values)


async def wait_for(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.02)
    return False


async def test_missing_binary_means_503_and_a_clear_error(tmp_path):
    progress = ProgressTracker()
    sup = Supervisor(settings(tmp_path, swpool=tmp_path / "no-such-swpool"), Metrics(), progress)
    first = sup.start()
    assert await wait_for(lambda: sup.info().last_error is not None)
    assert "no-such-swpool" in sup.info().last_error
    assert sup.state in ("starting", "restarting")
    with pytest.raises(PoolUnavailable) as e:
        await sup.request(header("ping"))
    assert e.value.retry_after >= 1
    assert progress.get(first).state == "failed"
    t0 = time.monotonic()
    await sup.stop()
    assert time.monotonic() - t0 < 3 and sup.state == "stopped"


async def test_a_pool_that_exits_while_starting_is_noticed_at_once(tmp_path):
    sup = Supervisor(settings(tmp_path, mpirun="/bin/false", swpool="/bin/true", startup_timeout_s=20),
                     Metrics(), ProgressTracker())
    t0 = time.monotonic()
    sup.start()
    assert await wait_for(lambda: "exited with code 1" in (sup.info().last_error or ""), timeout=10)
    assert time.monotonic() - t0 < 10         # not the 20 s start-up timeout
    assert await wait_for(lambda: sup.info().restarts >= 1, timeout=10)  # and it tries again
    assert sup.state in ("starting", "restarting")
    await sup.stop()


async def test_client_timeouts_and_the_stuck_rule_without_a_pool(tmp_path):
    ctx = zmq.asyncio.Context()
    client = PoolClient(ctx, f"ipc://{tmp_path}/nobody.sock", generation=1)
    client.open()
    t0 = time.monotonic()
    with pytest.raises(PoolTimeout):
        await client.request(header("ping"), timeout_s=0.1, budget_s=0.3)
    assert time.monotonic() - t0 < 0.5
    assert client.outstanding == 1            # the pool might still answer it: it stays accounted for
    assert client.stuck() is None             # within its budget
    await asyncio.sleep(0.35)
    assert "ping" in client.stuck()
    waiter = asyncio.create_task(client.request(header("status"), timeout_s=10, budget_s=10))
    await asyncio.sleep(0.05)
    client.close(PoolUnavailable("gone", 4))
    with pytest.raises(PoolUnavailable) as e:
        await waiter
    assert e.value.retry_after == 4
    with pytest.raises(PoolUnavailable):
        await client.request(header("ping"), timeout_s=1, budget_s=1)
    ctx.term()


def test_descendants_of_this_process_are_found(tmp_path):
    import subprocess
    child = subprocess.Popen(["sleep", "5"])
    try:
        import os
        assert child.pid in descendants(os.getpid())
    finally:
        child.kill()
        child.wait()
