# deps.py: what a route needs, as Annotated dependencies. A test overrides get_pool (or any
# other) through app.dependency_overrides to inject a fake, slow or failing pool.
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
from app.services import Services


def get_services(conn: HTTPConnection) -> Services:
    return conn.app.state.services


def get_settings(conn: HTTPConnection) -> Settings:
    return get_services(conn).settings


def get_pool(conn: HTTPConnection) -> PoolService:
    return get_services(conn).pool


def get_catalog(conn: HTTPConnection) -> DatasetCatalog:
    return get_services(conn).catalog


def get_loader(conn: HTTPConnection) -> DatasetLoader:
    return get_services(conn).loader


def get_progress(conn: HTTPConnection) -> ProgressTracker:
    return get_services(conn).progress


def get_metrics(conn: HTTPConnection) -> Metrics:
    return get_services(conn).metrics


ServicesDep = Annotated[Services, Depends(get_services)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
PoolDep = Annotated[PoolService, Depends(get_pool)]
CatalogDep = Annotated[DatasetCatalog, Depends(get_catalog)]
LoaderDep = Annotated[DatasetLoader, Depends(get_loader)]
ProgressDep = Annotated[ProgressTracker, Depends(get_progress)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
