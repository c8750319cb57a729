# pool.py: POST /pool, restart the pool (optionally with another rank count); the viewer's ranks selector.
from __future__ import annotations

import math
import time

from fastapi import APIRouter

from app.api.deps import LoaderDep, PoolDep, ServicesDep, SettingsDep
from app.errors import ApiError
from app.models import ErrorResponse, PoolRestartRequest, PoolRestartResponse
from app.pool_client import PoolError

router = APIRouter(tags=["service"])


@router.post("/pool", response_model=PoolRestartResponse, status_code=202,
             responses={409: {"model": ErrorResponse}, 422: {"model": ErrorResponse}, 429: {"model": ErrorResponse}},
             summary="Restart the pool, optionally with a new rank count")
async def restart_pool(body: PoolRestartRequest, pool: PoolDep, settings: SettingsDep,
                       loader: LoaderDep, services: ServicesDep) -> PoolRestartResponse:
    """An administrative action: needs the API token when one is set (app/core/guard.py), and at most
    one restart per settings.pool_restart_interval_s (429 with Retry-After)."""
    ranks = body.ranks if body.ranks is not None else (pool.info().ranks_wanted)
    if ranks > settings.max_ranks:
        raise ApiError(422, "invalid_request", f"ranks must be in [1, {settings.max_ranks}] (settings.max_ranks), got {ranks}",
                       field="ranks")
    now = time.monotonic()
    last = services.pool_restarted_at
    interval = settings.pool_restart_interval_s
    if last is not None and now - last < interval:
        wait = max(1, math.ceil(interval - (now - last)))
        raise ApiError(429, "rate_limited", f"the pool was restarted {now - last:.1f} s ago; at most one restart per "
                       f"{interval:g} s (settings.pool_restart_interval_s)", field="ranks",
                       headers={"Retry-After": str(wait)})
    try:
        progress_id = await pool.restart(ranks)
    except PoolError as e:
        raise ApiError(409, "invalid_request", str(e), field="ranks") from None
    services.pool_restarted_at = now
    loader.forget()
    return PoolRestartResponse(progress_id=progress_id, ranks=ranks)
