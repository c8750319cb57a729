# test_loader_background.py: a load nobody awaits (the one an upload starts) that fails leaves its failure in its
# progress task only. It used to end as asyncio's "Task exception was never retrieved" with a traceback and the
# pool's raw message (an absolute path: "/tmp/.../big.u8.raw: cannot open for reading") in the server log.
from __future__ import annotations

import asyncio
import gc

from app.loader import DatasetLoader
from app.pool_client import PoolReplyError
from app.progress import ProgressTracker


class FailingPool:
    state = "up"

    async def request(self, header, timeout_s=None, budget_s=None):
        await asyncio.sleep(0)
        raise PoolReplyError({"code": "bad_dataset", "message": "/srv/x/big.u8.raw: cannot open for reading"}, {})


async def test_a_failed_background_load_is_reported_once_in_its_progress():
    reported = []
    loop = asyncio.get_running_loop()
    loop.set_exception_handler(lambda _, context: reported.append(context.get("message")))
    try:
        loader = DatasetLoader(ProgressTracker(), load_timeout_s=5.0)
        task = loader.start_load(FailingPool(), "big")
        for _ in range(20):
            await asyncio.sleep(0.01)
            if task.info.state != "running":
                break
        assert task.info.state == "failed" and "bad_dataset" in task.info.message
        assert "/srv/x" not in task.info.message  # the progress shows the data set's file name, not its folders
        gc.collect()
        await asyncio.sleep(0)
        assert not reported, reported
    finally:
        loop.set_exception_handler(None)
