# deps.py: what a route needs, as Annotated dependencies. A test overrides get_pool (or any
# other) through app.dependency_overrides to inject a fake, slow or failing pool.
#
# The dependencies are `async def` on purpose: FastAPI runs a plain `def` dependency in the
# thread pool, and a render needs four of them, so each POST /render paid four thread hops
# (about 0.3 ms of its latency on 2 cores) to read attributes.
from __future__ import annotations

from typing import Annotated

from fastapi import Depends
from starlette.requests import HTTPConnection

from app.catalog import DatasetCatalog
from app.core.metrics import Metrics
from app.core.settings import Settings
from app.loader import DatasetLoader
from app.pool_service import PoolService
from app.progress import ProgressTracker
from app.quota import DiskQuota
from app.services import Services


def _services(conn: HTTPConnection) -> Services:
    return conn.app.state.services


async def get_services(conn: HTTPConnection) -> Services:
    return _services(conn)


async def get_settings(conn: HTTPConnection) -> Settings:
    return _services(conn).settings


async def get_pool(conn: HTTPConnection) -> PoolService:
    return _services(conn).pool


async def get_catalog(conn: HTTPConnection) -> DatasetCatalog:
    return _services(conn).catalog


async def get_loader(conn: HTTPConnection) -> DatasetLoader:
    return _services(conn).loader


async def get_progress(conn: HTTPConnection) -> ProgressTracker:
    return _services(conn).progress


async def get_metrics(conn: HTTPConnection) -> Metrics:
    return _services(conn).metrics


async def get_quota(conn: HTTPConnection) -> DiskQuota:
    return _services(conn).quota


ServicesDep = Annotated[Services, Depends(get_services)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
PoolDep = Annotated[PoolService, Depends(get_pool)]
CatalogDep = Annotated[DatasetCatalog, Depends(get_catalog)]
LoaderDep = Annotated[DatasetLoader, Depends(get_loader)]
ProgressDep = Annotated[ProgressTracker, Depends(get_progress)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
QuotaDep = Annotated[DiskQuota, Depends(get_quota)]
