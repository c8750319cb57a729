# services.py: the long-lived objects of one app instance, reached by routes through app/api/deps.py.
from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any

from app.catalog import DatasetCatalog
from app.core.busy_line import BusyLine
from app.core.metrics import Metrics
from app.core.reply_memory import ReplyMemory
from app.core.settings import Settings
from app.loader import DatasetLoader
from app.models import PoolInfo
from app.pool_client import PoolReply, PoolUnavailable
from app.progress import ProgressTracker
from app.quota import DiskQuota


class NoPool:
    """The pool of an app started with pool_autostart = False and nothing injected: always stopped."""

    def __init__(self, settings: Settings):
        self.settings = settings

    state = "stopped"
    ranks = None

    def info(self) -> PoolInfo:
        return PoolInfo(state="stopped", managed=False, endpoint=self.settings.pool_endpoint,
                        ranks_wanted=self.settings.ranks, retry_after_s=self.retry_after())

    def retry_after(self) -> int:
        return self.settings.retry_after_s

    async def request(self, header: dict[str, Any], *, timeout_s: float | None = None,
                      budget_s: float | None = None) -> PoolReply:
        raise PoolUnavailable("the pool is not running (pool_autostart is false)", self.retry_after())

    async def restart(self, ranks: int | None = None) -> str:
        raise PoolUnavailable("the pool is not managed by this server", self.retry_after())


@dataclass
class Services:
    settings: Settings
    metrics: Metrics
    progress: ProgressTracker
    catalog: DatasetCatalog
    loader: DatasetLoader
    quota: DiskQuota                              # disk of the uploads and the pool's cache
    reply_memory: ReplyMemory                     # server memory of the replies in flight
    conversions: asyncio.Semaphore                # uploads checked and converted at once (settings.max_concurrent_uploads)
    busy_line: BusyLine                           # the order in which REST renders get the pool queue's places
    pool: Any = None                              # a PoolService: the Supervisor, NoPool, or a test's fake
    streams: set = field(default_factory=set)     # open WebSocket sessions
    pool_restarted_at: float | None = None        # monotonic time of the last POST /pool restart (rate limit)

    @classmethod
    def create(cls, settings: Settings) -> "Services":
        progress = ProgressTracker()
        return cls(settings=settings, metrics=Metrics(), progress=progress, catalog=DatasetCatalog(settings),
                   loader=DatasetLoader(progress, settings.load_timeout_s), quota=DiskQuota(settings),
                   reply_memory=ReplyMemory(settings.max_reply_memory_bytes, settings.retry_after_s),
                   conversions=asyncio.Semaphore(settings.max_concurrent_uploads),
                   busy_line=BusyLine(settings.busy_answer_delay_s, settings.busy_held_max),
                   pool=NoPool(settings))
