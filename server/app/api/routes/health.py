# health.py: GET /health, the pool's state, its ranks and resident data sets (503 while it is not up).
#
# Answered from what the server already knows, never from a request behind the render queue: the pool's
# state and the age of its last reply (heartbeats while idle, every reply while busy) from the supervisor,
# the data sets from the last status reply (refreshed in the background, not awaited).
from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from app.api.deps import LoaderDep, PoolDep, SettingsDep
from app.models import HealthResponse

router = APIRouter(tags=["service"])


@router.get("/health", response_model=HealthResponse, responses={503: {"model": HealthResponse}},
            summary="Service and pool health")
async def health(pool: PoolDep, loader: LoaderDep, settings: SettingsDep) -> JSONResponse:
    info = pool.info()
    up = info.state == "up"
    silent = up and info.last_heartbeat_s is not None and info.last_heartbeat_s > settings.heartbeat_timeout_s
    if up:
        loader.refresh_in_background(pool)
    status = loader.status or {}
    if silent:
        info.last_error = (f"the pool has not answered for {info.last_heartbeat_s:.1f} s "
                           f"(settings.heartbeat_timeout_s = {settings.heartbeat_timeout_s:g})")
    body = HealthResponse(
        status="ok" if up and not silent else "unresponsive" if silent
        else "starting" if info.state in ("starting", "restarting") else "unavailable",
        pool=info, datasets=status.get("datasets") or sorted(loader.resident),
        requests_served=status.get("requests_served"), memory_limit_bytes=status.get("memory_limit_bytes"))
    if isinstance(status.get("ranks"), int):
        body.pool.ranks = status["ranks"]
    ok = up and not silent
    headers = {} if ok else {"Retry-After": str(pool.retry_after())}
    return JSONResponse(body.model_dump(mode="json"), status_code=200 if ok else 503, headers=headers)
