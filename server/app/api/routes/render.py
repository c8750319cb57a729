# render.py: POST /render, one frame as an image (or as JSON with the full reply metadata).
from __future__ import annotations

import base64
import json
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response
from starlette.types import Receive, Scope, Send

from app.api.deps import PoolDep, ServicesDep
from app.core.request_metrics import SCOPE_T0
from app.models import ErrorResponse, RenderJsonResponse, RenderMetadata, RenderRequest
from app.render_service import RenderResult, render

router = APIRouter(tags=["render"])

ERRORS = {status: {"model": ErrorResponse} for status in (400, 404, 413, 422, 500, 503, 504)}


@router.post(
    "/render",
    response_class=Response,
    responses={200: {"model": RenderJsonResponse,
                     "content": {"image/png": {}, "image/jpeg": {}, "application/octet-stream": {}},
                     "description": "the image; per-stage timings in Server-Timing (JSON with ?metadata=true)"},
               **ERRORS},
    summary="Render one frame",
)
async def render_frame(
    body: RenderRequest, request: Request, pool: PoolDep, services: ServicesDep,
    metadata: Annotated[bool, Query(description="answer JSON: the reply metadata and the image in base64")] = False,
) -> Response:
    """Renders `body` on the pool. The image comes with its Content-Type and a `Server-Timing`
    header (pool stages: repartition, render, warp, composite, encode, total; server: queue,
    pool round trip, server). `?metadata=true` (or `Accept: application/json`) returns the
    whole reply header as JSON instead, the image base64-encoded."""
    # FastAPI solves each dependency at ~10 us a request; the pool stays one of its own (tests override it).
    as_json = metadata or request.headers.get("accept", "").startswith("application/json")
    result = await render(body, pool=pool, catalog=services.catalog, settings=services.settings, metrics=services.metrics,
                          started=request.scope.get(SCOPE_T0), memory=services.reply_memory, metadata_body=as_json)
    headers = {"Server-Timing": result.server_timing, "Cache-Control": "no-store",
               "X-Image-Width": str(result.metadata.get("width", body.width)),
               "X-Image-Height": str(result.metadata.get("height", body.height))}
    if result.metadata.get("estimate") is not None:  # the expected RMSE, or why there is none (docs/estimate.md)
        rmse = result.metadata.get("estimated_rmse")
        headers["X-Estimated-RMSE"] = f"{rmse:.3f}" if isinstance(rmse, (int, float)) else str(result.metadata["estimate"])
    if as_json:
        return ReplyResponse(result, metadata_json(result), media_type="application/json", headers=headers)
    return ReplyResponse(result, result.image, media_type=result.content_type, headers=headers)


class ReplyResponse(Response):
    """A render's response: its reply memory is released once it is sent, or failed to be (client gone)."""

    def __init__(self, result: RenderResult, content, **kwargs):
        self._result = result
        try:
            super().__init__(content, **kwargs)
        except BaseException:
            result.release()
            raise

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            self._result.release()


def metadata_json(result: RenderResult) -> bytes:
    """The RenderJsonResponse body, with the base64 image spliced in as bytes: base64 is plain ASCII, so it
    needs no escaping, and json-encoding it as a string cost ~1 ms per 256x256 frame (4 ms at 512x512)."""
    meta = RenderMetadata.model_validate(result.metadata).model_dump(mode="json")
    head = json.dumps({"metadata": meta}, ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()
    return head[:-1] + b',"image_base64":"' + base64.b64encode(result.image) + b'"}'

