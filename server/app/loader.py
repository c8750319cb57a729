# loader.py: asks the pool to load data sets (with progress) and remembers which ones are resident.
#
# The pool loads a data set on first use anyway; an explicit `load` lets the server
# show a progress bar for the slow part (reading and classifying) and keeps the first
# frame of a new data set from timing out as a render. Concurrent asks for the same
# name share one load.
from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from app.errors import from_pool_error, scrub
from app.pool_client import PoolError, PoolReplyError, PoolUnavailable, header
from app.pool_service import PoolService
from app.progress import ProgressTask, ProgressTracker

log = logging.getLogger("shearwater.loader")

STATUS_CACHE_S = 2.0  # a status reply is reused this long by /health and /datasets


class DatasetLoader:
    def __init__(self, progress: ProgressTracker, load_timeout_s: float):
        self.progress = progress
        self.load_timeout_s = load_timeout_s
        self.loaded: set[str] = set()       # names this server loaded into the current pool
        self.reported: set[str] = set()     # names the pool's last status reply listed
        self.status: dict[str, Any] | None = None
        self._status_at = 0.0
        self._status_generation: int | None = None
        self._loads: dict[str, tuple[ProgressTask, asyncio.Task]] = {}
        self._refresh: asyncio.Task | None = None  # the background status refresh of /health

    @property
    def resident(self) -> set[str]:
        """Data sets the pool holds, as far as the server knows."""
        return self.loaded | self.reported

    def forget(self) -> None:
        """The pool restarted: nothing is resident any more."""
        self.loaded.clear()
        self.reported.clear()
        self.status = None
        self._status_at = 0.0

    def loading(self, name: str) -> ProgressTask | None:
        entry = self._loads.get(name)
        return entry[0] if entry else None

    def start_load(self, pool: PoolService, name: str) -> ProgressTask:
        """Starts (or joins) a load of `name`; returns its progress task at once."""
        if name in self._loads:
            return self._loads[name][0]
        task = self.progress.start("load", f"loading and classifying {name}", "queued", None)
        job = asyncio.create_task(self._load(pool, name, task), name=f"load-{name}")
        self._loads[name] = (task, job)
        job.add_done_callback(lambda _: self._loads.pop(name, None))
        # Its failure is in the progress task (and raised to whoever awaits it): a load nobody awaits (an upload's)
        # must not also log "Task exception was never retrieved" with the pool's raw message.
        job.add_done_callback(lambda j: j.cancelled() or j.exception())
        return task

    async def ensure_loaded(self, pool: PoolService, name: str) -> dict[str, Any]:
        """Loads `name` unless resident; raises what the pool raised."""
        if name in self.resident:
            return {"dataset": name, "load_ms": 0.0}
        self.start_load(pool, name)
        _, job = self._loads.get(name, (None, None))
        if job is None:  # finished between the two lines
            return {"dataset": name, "load_ms": None}
        return await asyncio.shield(job)

    async def _load(self, pool: PoolService, name: str, task: ProgressTask) -> dict[str, Any]:
        t0 = time.monotonic()
        task.update("reading and classifying in the pool", None)
        try:
            reply = await pool.request(header("load", dataset=name), timeout_s=self.load_timeout_s,
                                       budget_s=self.load_timeout_s)
        except PoolReplyError as e:
            task.fail(f"{e.error.get('code')}: {from_pool_error(e.error, name).message}")
            raise
        except PoolError as e:
            task.fail(scrub(str(e)))
            raise
        self.loaded.add(name)
        load_ms = reply.header.get("load_ms")
        task.done(f"{name} loaded in {load_ms if load_ms is not None else (time.monotonic() - t0) * 1000:.0f} ms")
        return {"dataset": name, "load_ms": load_ms}

    def refresh_in_background(self, pool: PoolService) -> None:
        """Starts a status refresh if the cached reply is old and none is in flight; never waits for it."""
        if self._refresh is not None and not self._refresh.done():
            return
        if self.status is not None and time.monotonic() - self._status_at < STATUS_CACHE_S:
            return
        self._refresh = asyncio.create_task(self.refresh_status(pool), name="status-refresh")

    async def refresh_status(self, pool: PoolService, max_age_s: float = STATUS_CACHE_S) -> dict[str, Any] | None:
        """The pool's status reply (cached briefly), or None when it cannot be had quickly."""
        if self.status is not None and time.monotonic() - self._status_at < max_age_s:
            return self.status
        if pool.state != "up":
            return None
        try:
            reply = await pool.request(header("status"), timeout_s=2.0, budget_s=5.0)
        except PoolUnavailable:
            return None
        except PoolError as e:
            log.info("status request failed: %s", e)
            return self.status
        self.status = reply.header
        self._status_at = time.monotonic()
        names = set()
        for d in reply.header.get("datasets") or []:
            n = d.get("name") if isinstance(d, dict) else d if isinstance(d, str) else None
            if n:
                names.add(n)
        self.reported = names
        return self.status
