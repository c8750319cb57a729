# datasets.py: GET /datasets, POST /datasets (upload), POST /datasets/{name}/load, GET /datasets/{name}/histogram.
from __future__ import annotations

import asyncio
import errno
import logging
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, Query, Request, UploadFile
from pydantic import BaseModel, Field

from app.api.deps import CatalogDep, LoaderDep, MetricsDep, PoolDep, ProgressDep, QuotaDep, ServicesDep, SettingsDep
from app.core.limits import SCOPE_PROGRESS
from app.errors import ApiError, unavailable
from app.histogram import DEFAULT_BINS, MAX_BINS, histograms
from app.models import DatasetList, ErrorResponse, HistogramResponse, LoadResponse, UploadResponse
from app.request_schema import dataset_name_error
from app.pool_client import PoolError, header
from app.quota import QuotaError
from app.uploads import (UploadError, base_name, detect_format, store_nifti, store_nrrd, store_raw, stored_files,
                         unique_name)

router = APIRouter(tags=["datasets"])
log = logging.getLogger("shearwater.datasets")

COPY_CHUNK = 1 << 20
_reserved: set[str] = set()  # names of uploads being stored right now


@router.get("/datasets", response_model=DatasetList, summary="Data sets the pool can render")
async def list_datasets(catalog: CatalogDep, loader: LoaderDep, pool: PoolDep) -> DatasetList:
    found = await catalog.all(fresh=True)
    await loader.refresh_status(pool)
    out = []
    for info in found.values():
        out.append(info.model_copy(update={"resident": info.name in loader.resident}))
    return DatasetList(datasets=out)


def _save(upload: UploadFile, folder: Path) -> Path:
    """Copies the spooled upload into a private file in the upload folder (blocking)."""
    fd, tmp = tempfile.mkstemp(prefix=".incoming-", dir=folder)
    try:
        with os.fdopen(fd, "wb") as out:
            upload.file.seek(0)
            shutil.copyfileobj(upload.file, out, COPY_CHUNK)
    except BaseException:  # a full disk: no partial file stays
        os.unlink(tmp)
        raise
    return Path(tmp)


DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def _discard(folder: Path, name: str) -> None:
    """Removes what a failed upload of `name` wrote (its name was reserved: nothing else has it)."""
    for path in stored_files(folder, name):
        path.unlink(missing_ok=True)


@router.post(
    "/datasets", response_model=UploadResponse, status_code=201,
    responses={400: {"model": ErrorResponse}, 413: {"model": ErrorResponse}, 422: {"model": ErrorResponse},
               507: {"model": ErrorResponse}},
    summary="Upload a data set (raw + JSON sidecar, NRRD, or NIfTI)",
)
async def upload_dataset(
    request: Request, settings: SettingsDep, catalog: CatalogDep, loader: LoaderDep, pool: PoolDep,
    progress: ProgressDep, metrics: MetricsDep, quota: QuotaDep, services: ServicesDep,
    file: Annotated[UploadFile, File(description="the volume: raw voxels (with `sidecar`), .nrrd, .nii or .nii.gz")],
    sidecar: Annotated[UploadFile | None, File(description="JSON sidecar for raw voxels (dims, dtype, spacing, ...)")] = None,
    name: Annotated[str | None, Form(description="data set name wanted; the server may add -2, -3, ...")] = None,
    format: Annotated[Literal["raw", "nrrd", "nifti"] | None, Form(description="default: detected")] = None,
) -> UploadResponse:
    """Stores the volume as NAME.json + NAME.<dtype>.raw in the server's upload folder (a data folder
    of the pool): NIfTI is converted with nibabel, NRRD checked and converted with pynrrd, raw data
    checked against its sidecar. The name is the server's: never a client path. Progress: GET
    /progress/{progress_id} (send `X-Progress-Id` to choose the id and watch the body arrive).
    Disk: 507 naming settings.upload_quota_bytes or the free space, before anything is written."""
    task = request.scope.get(SCOPE_PROGRESS) or progress.start("upload", "upload", "received", 0.5)
    folder = settings.upload_dir
    incoming: Path | None = None
    stored: str | None = None
    stored_ok = False
    room = quota.room()
    try:
        base = base_name(name, file.filename)
        head = await file.read(4096)
        kind = format or detect_format(head) or "raw"
        if kind == "raw" and sidecar is None:
            raise UploadError("sidecar", "raw voxels need a JSON sidecar (form field sidecar); "
                                         "or upload an .nrrd or .nii / .nii.gz file")
        task.update("storing", 0.55, f"{kind} upload")
        await asyncio.to_thread(folder.mkdir, parents=True, exist_ok=True)
        taken = set(await catalog.all(fresh=True)) | _reserved
        stored = unique_name(base, taken)
        _reserved.add(stored)
        task.info.label = f"upload of {stored}"
        await asyncio.to_thread(room.need, stored=0, temp=file.size or 0)  # the private copy made next
        incoming = await asyncio.to_thread(_save, file, folder)
        if kind == "raw":
            assert sidecar is not None
            sidecar_bytes = await sidecar.read((1 << 20) + 1)
            def work():
                with open(incoming, "rb") as data:
                    return store_raw(sidecar_bytes, data, folder, stored, settings.max_voxels, settings.max_upload_bytes,
                                     room)
        elif kind == "nrrd":
            def work():
                return store_nrrd(incoming, folder, stored, settings.max_voxels, settings.max_upload_bytes, room)
        else:
            def work():
                return store_nifti(incoming, folder, stored, settings.max_voxels, settings.max_upload_bytes, room)
        async with services.conversions:  # each may hold twice its volume in memory
            task.update("checking and converting", 0.7)
            await asyncio.to_thread(work)
        stored_ok = True
    except (UploadError, QuotaError) as e:
        task.fail(e.message)
        metrics.uploads.labels("rejected").inc()
        code = {413: "too_large", 507: "insufficient_storage"}.get(e.status, "invalid_request")
        raise ApiError(e.status, code, e.message, field=e.field) from None
    except OSError as e:
        if e.errno not in DISK_FULL:
            raise
        message = (f"the upload folder's disk filled while the upload was stored ({os.strerror(e.errno)}); "
                   f"nothing was stored")
        task.fail(message)
        metrics.uploads.labels("rejected").inc()
        raise ApiError(507, "insufficient_storage", message, field="file") from None
    finally:
        if incoming is not None:
            await asyncio.to_thread(incoming.unlink, missing_ok=True)
        if stored is not None:
            if not stored_ok:
                await asyncio.to_thread(_discard, folder, stored)
            _reserved.discard(stored)
        room.close()
    catalog.invalidate()
    info = await catalog.find(stored)
    if info is None:  # a folder earlier in the list holds the same name: cannot happen with unique_name
        raise ApiError(500, "internal", f"stored {stored} but cannot find it again")
    metrics.uploads.labels("stored").inc()
    task.done(f"stored as {stored}")
    load_id = None
    if pool.state == "up":
        load_id = loader.start_load(pool, stored).id
    return UploadResponse(dataset=info, progress_id=task.id, converted_from=kind, load_progress_id=load_id)


async def _known(name: str, catalog: CatalogDep) -> None:
    """404 naming `name` unless it is a data set of the catalog."""
    if dataset_name_error(name) is not None or await catalog.find(name) is None:
        raise ApiError(404, "not_found", f'unknown data set "{name}" (GET /datasets lists them)', field="name")


@router.post("/datasets/{name}/load", response_model=LoadResponse, status_code=202,
             responses={404: {"model": ErrorResponse}, 503: {"model": ErrorResponse}},
             summary="Load (read and classify) a data set in the pool; progress at /progress/{progress_id}")
async def load_dataset(name: str, catalog: CatalogDep, loader: LoaderDep, pool: PoolDep) -> LoadResponse:
    await _known(name, catalog)
    if pool.state != "up":
        raise unavailable(f"the pool is {pool.state}; retry shortly", pool.retry_after())
    if name in loader.resident:
        task = loader.progress.start("load", f"{name} is resident", "done", 1.0)
        task.done(f"{name} is already loaded")
        return LoadResponse(dataset=name, load_ms=0.0, progress_id=task.id)
    task = loader.start_load(pool, name)
    return LoadResponse(dataset=name, progress_id=task.id)


@router.get("/datasets/{name}/histogram", response_model=HistogramResponse,
            responses={404: {"model": ErrorResponse}, 422: {"model": ErrorResponse}},
            summary="Voxel counts over the data set's value range (for the transfer-function editor)")
async def dataset_histogram(
    name: str, catalog: CatalogDep,
    bins: Annotated[int, Query(ge=1, le=MAX_BINS, description=f"bins, 1..{MAX_BINS}")] = DEFAULT_BINS,
    log: Annotated[bool, Query(description="also return log10(1 + count) per bin")] = False,
) -> HistogramResponse:
    """Computed from the stored voxels (memory-mapped, or inflated in bounded chunks), cached per data set."""
    await _known(name, catalog)
    return await histograms.histogram(catalog, name, bins, log)


class DeleteResponse(BaseModel):
    dataset: str = Field(..., description="the data set deleted")
    freed_bytes: int = Field(..., description="bytes of disk given back: its stored files and the pool's cache entries")
    unloaded: bool | None = Field(None, description="whether the pool held it (null: the pool was not up; "
                                                    "a pool that starts later has nothing of it)")


@router.delete("/datasets/{name}", response_model=DeleteResponse,
               responses={403: {"model": ErrorResponse}, 404: {"model": ErrorResponse}, 409: {"model": ErrorResponse}},
               summary="Delete an uploaded data set: its files, the pool's cache entries, and its copy in the pool")
async def delete_dataset(name: str, settings: SettingsDep, catalog: CatalogDep, loader: LoaderDep, pool: PoolDep,
                         quota: QuotaDep) -> DeleteResponse:
    """Only uploads (settings.upload_dir) can be deleted; bundled data folders are read-only. The sidecar goes
    first, so the data set is gone from GET /datasets and from renders at once; the pool drops it from every
    rank (`unload`), so a data set uploaded later under the same name is never served from the old voxels."""
    await _known(name, catalog)
    info = await catalog.find(name)
    if info is None or info.origin != "uploaded":
        raise ApiError(403, "forbidden", f'data set "{name}" is bundled (a data folder), not an upload: only uploads '
                                         f"can be deleted", field="name")
    if name in _reserved:
        raise ApiError(409, "conflict", f'data set "{name}" is being stored right now; retry when its upload ends',
                       field="name")
    files = sorted(stored_files(settings.upload_dir, name), key=lambda p: p.suffix != ".json")  # the sidecar first

    def remove() -> int:
        freed = 0
        for path in files:
            try:
                freed += path.stat().st_size
                path.unlink()
            except FileNotFoundError:
                pass
        return freed + quota.remove_cache_of(name)

    freed = await asyncio.to_thread(remove)
    catalog.invalidate()
    loader.loaded.discard(name)
    loader.reported.discard(name)
    unloaded = None
    if pool.state == "up":
        try:
            reply = await pool.request(header("unload", dataset=name), timeout_s=settings.render_timeout_s,
                                       budget_s=settings.render_timeout_s)
            unloaded = bool(reply.header.get("unloaded"))
        except PoolError as e:  # the pool restarts with nothing resident; its catalog no longer finds the name
            log.info("unload of deleted data set %s: %s", name, e)
    return DeleteResponse(dataset=name, freed_bytes=freed, unloaded=unloaded)
