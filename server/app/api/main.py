# main.py: the API router, one router per file in app/api/routes/.
from fastapi import APIRouter

from app.api.routes import datasets, health, metrics, pool, presets, progress, render, ws
from app.models import ErrorResponse

# Errors any route may answer with (app/errors.py's body), documented once so the OpenAPI schema covers them:
# a body that is not JSON (400), a missing API token (401), a foreign Origin or Host (403), a body over its limit
# (413), a field outside its limit (422), the pool not up (503).
COMMON_ERRORS = {status: {"model": ErrorResponse} for status in (400, 401, 403, 413, 422, 503)}

api_router = APIRouter()
for module in (render, ws, datasets, presets, health, metrics, progress, pool):
    api_router.include_router(module.router, responses=COMMON_ERRORS)
