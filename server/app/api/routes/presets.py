# presets.py: GET /presets, the transfer function presets and the partition methods.
from __future__ import annotations

from fastapi import APIRouter

from app.models import PresetList
from app.presets import PRESETS

router = APIRouter(tags=["catalogue"])


@router.get("/presets", response_model=PresetList, summary="Transfer function presets and partition methods")
async def list_presets() -> PresetList:
    return PresetList(presets=list(PRESETS))
