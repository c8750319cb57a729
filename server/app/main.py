# main.py: assembles the Shearwater FastAPI app (no logic here).
#
#   uvicorn --app-dir server app.main:app       or       python -m app   (prints the URL)
from __future__ import annotations

import gc
import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app.api.main import api_router
from app.api.routes.render import RenderFastPath
from app.core.guard import GuardMiddleware, exposure_error
from app.core.limits import BodyLimitMiddleware
from app.core.request_metrics import RequestMetricsMiddleware
from app.core.shed import LoadShedMiddleware
from app.core.settings import Settings
from app.errors import install_handlers
from app.json_depth import JsonDepthMiddleware
from app.services import Services
from app.supervisor import Supervisor, prepare_upload_dir

VERSION = "0.1.0"
log = logging.getLogger("shearwater")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    refusal = exposure_error(settings)
    if refusal is not None:
        raise SystemExit(f"Shearwater: {refusal}")
    services = Services.create(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        supervisor = None
        prepare_upload_dir(settings)
        if settings.pool_autostart:
            supervisor = Supervisor(settings, services.metrics, services.progress)
            supervisor.on_up.append(lambda: _after_pool_start(services, supervisor))
            supervisor.on_place_freed.append(services.busy_line.place_freed)
            services.pool = supervisor
            supervisor.start()
        # What start-up made (modules, the app, the models: ~90k objects) is kept out of the collector: otherwise a
        # full collection walks it all every ~20000 requests, a 55-60 ms stop of every render in flight.
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            if supervisor is not None:
                await supervisor.stop()

    # telemetry off: FastAPI's native OpenTelemetry looked up the global tracer and meter providers on
    # every request (to find them unconfigured); the service exports its own Prometheus metrics.
    app = FastAPI(title="Shearwater", version=VERSION, lifespan=lifespan, docs_url="/docs",
                  telemetry={"tracing": False, "metrics": False, "logs": False},
                  description="Parallel shear-warp volume rendering service: renders, a WebSocket stream "
                              "for the viewer at /, data set uploads, health and Prometheus metrics.")
    app.state.services = services
    install_handlers(app)
    app.add_middleware(JsonDepthMiddleware, services=services)  # inside the body limit: reads bounded bodies only
    app.add_middleware(BodyLimitMiddleware, services=services)
    app.add_middleware(LoadShedMiddleware, services=services)  # inside the guard: a foreign page gets 403 first
    app.add_middleware(GuardMiddleware, settings=settings)  # inside the metrics: refusals are counted too
    app.add_middleware(RequestMetricsMiddleware, metrics=services.metrics)
    # Outermost: the common POST /render makes every check above itself, in one layer; anything they would refuse,
    # and every other request, goes through them and the route unchanged.
    app.add_middleware(RenderFastPath, services=services)
    app.include_router(api_router)
    app.mount("/results", StaticFiles(directory=settings.results_dir, check_dir=False), name="results")
    app.mount("/", StaticFiles(directory=settings.web_dir, html=True, check_dir=False), name="web")
    return app


async def _after_pool_start(services: Services, supervisor: Supervisor) -> None:
    """After every pool start: forget what the old pool had loaded, preload the default data set."""
    services.loader.forget()
    s = services.settings
    host = "127.0.0.1" if s.host in ("0.0.0.0", "::") else s.host
    log.info("pool up with %s ranks; viewer at http://%s:%d/", supervisor.ranks, host, s.port)
    name = services.settings.default_dataset
    if await services.catalog.find(name) is not None:
        try:
            await services.loader.ensure_loaded(supervisor, name)
        except Exception as e:  # noqa: BLE001 - the preload is a convenience; renders report real errors
            log.warning("preloading %s failed: %s", name, e)


app = create_app()
