# progress.py: GET /progress and /progress/{id}, the state of long operations (uploads, loads, pool starts).
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from app.api.deps import ProgressDep
from app.errors import ApiError
from app.models import ErrorResponse, ProgressInfo, ProgressList

router = APIRouter(tags=["service"])


@router.get("/progress", response_model=ProgressList, summary="Recent long operations, newest last")
async def list_progress(progress: ProgressDep,
                        running: Annotated[bool, Query(description="only the running ones")] = False) -> ProgressList:
    return ProgressList(tasks=progress.list(running_only=running))


@router.get("/progress/{task_id}", response_model=ProgressInfo, responses={404: {"model": ErrorResponse}})
async def get_progress(task_id: str, progress: ProgressDep) -> ProgressInfo:
    info = progress.get(task_id)
    if info is None:
        raise ApiError(404, "not_found", f'no operation with id "{task_id}"', field="task_id")
    return info
