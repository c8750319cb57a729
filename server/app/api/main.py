# main.py: the API router, one router per file in app/api/routes/.
from fastapi import APIRouter

from app.api.routes import datasets, health, metrics, pool, presets, progress, render, ws

api_router = APIRouter()
for module in (render, ws, datasets, presets, health, metrics, progress, pool):
    api_router.include_router(module.router)
