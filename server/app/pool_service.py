# pool_service.py: the interface the routes use to reach the pool.
#
# The supervisor (app/supervisor.py) is the real implementation; route tests inject a
# fake, slow or failing one through app/api/deps.py. Nothing else stands in for the pool.
from __future__ import annotations

from typing import Any, Protocol

from app.models import PoolInfo
from app.pool_client import PoolReply


class PoolService(Protocol):
    """A pool that may be starting, up, restarting or down."""

    @property
    def state(self) -> str:  # "stopped" | "starting" | "up" | "restarting" | "down"
        ...

    @property
    def ranks(self) -> int | None:  # rank count of the running pool
        ...

    def info(self) -> PoolInfo:
        ...

    def retry_after(self) -> int:
        """Seconds a client should wait before it tries again."""
        ...

    async def request(self, header: dict[str, Any], *, timeout_s: float | None = None,
                      budget_s: float | None = None) -> PoolReply:
        """Sends one request. Raises PoolUnavailable (503), PoolTimeout (504) or PoolReplyError (ok: false)."""
        ...

    async def restart(self, ranks: int | None = None) -> str:
        """Restarts the pool (with a new rank count); returns the progress id of the start."""
        ...
