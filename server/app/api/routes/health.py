# health.py: GET /health, the pool's state, its ranks and resident data sets (503 while it is not up).
from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from app.api.deps import LoaderDep, PoolDep
from app.models import HealthResponse

router = APIRouter(tags=["service"])


@router.get("/health", response_model=HealthResponse, responses={503: {"model": HealthResponse}},
            summary="Service and pool health")
async def health(pool: PoolDep, loader: LoaderDep) -> JSONResponse:
    info = pool.info()
    status = await loader.refresh_status(pool) if info.state == "up" else None
    body = HealthResponse(
        status="ok" if info.state == "up" else "starting" if info.state in ("starting", "restarting") else "unavailable",
        pool=info, datasets=(status or {}).get("datasets") or sorted(loader.resident),
        requests_served=(status or {}).get("requests_served"), memory_limit_bytes=(status or {}).get("memory_limit_bytes"))
    if isinstance((status or {}).get("ranks"), int):
        body.pool.ranks = status["ranks"]
    headers = {} if info.state == "up" else {"Retry-After": str(pool.retry_after())}
    return JSONResponse(body.model_dump(mode="json"), status_code=200 if info.state == "up" else 503, headers=headers)
