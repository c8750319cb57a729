# pool.py: POST /pool, restart the pool (optionally with another rank count); the viewer's ranks selector.
from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import LoaderDep, PoolDep, SettingsDep
from app.errors import ApiError
from app.models import ErrorResponse, PoolRestartRequest, PoolRestartResponse
from app.pool_client import PoolError

router = APIRouter(tags=["service"])


@router.post("/pool", response_model=PoolRestartResponse, status_code=202,
             responses={409: {"model": ErrorResponse}, 422: {"model": ErrorResponse}},
             summary="Restart the pool, optionally with a new rank count")
async def restart_pool(body: PoolRestartRequest, pool: PoolDep, settings: SettingsDep,
                       loader: LoaderDep) -> PoolRestartResponse:
    ranks = body.ranks if body.ranks is not None else (pool.info().ranks_wanted)
    if ranks > settings.max_ranks:
        raise ApiError(422, "invalid_request", f"ranks must be in [1, {settings.max_ranks}] (settings.max_ranks), got {ranks}",
                       field="ranks")
    try:
        progress_id = await pool.restart(ranks)
    except PoolError as e:
        raise ApiError(409, "invalid_request", str(e), field="ranks") from None
    loader.forget()
    return PoolRestartResponse(progress_id=progress_id, ranks=ranks)
