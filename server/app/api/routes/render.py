# render.py: POST /render, one frame as an image (or as JSON with the full reply metadata).
#
# Two ways in, one behaviour. The FastAPI route below is what the OpenAPI schema describes and what answers every
# request the lean path leaves to it. RenderFastPath (an ASGI middleware, innermost: behind the guard, the load
# shedding and the body limits) answers the common request itself: POST /render, a JSON body, no query string.
# FastAPI spends about 60% of such a request's server time on routing, dependency solving and its request
# and response objects (a profile with a pool that answers at once); the lean path parses and validates the body
# as FastAPI does (json.loads, then the same pydantic model) and calls the same render(). A body that does not
# validate, or anything unusual (?metadata=true, another content type, a dependency override it cannot honour), is
# handed to the route unchanged, so every error is FastAPI's and the 422 messages are the same.
from __future__ import annotations

import base64
import inspect
import json
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response
from starlette.types import ASGIApp, Receive, Scope, Send

from app.api.deps import PoolDep, ServicesDep, get_pool, get_services
from app.core.request_metrics import SCOPE_T0
from app.core.asgi_body import read_body, replaying
from app.errors import ApiError
from app.models import ErrorResponse, RenderJsonResponse, RenderMetadata, RenderRequest
from app.render_service import RenderResult, render

router = APIRouter(tags=["render"])

RENDER_PATH = "/render"
_NOT_PLAIN = inspect.CO_COROUTINE | inspect.CO_GENERATOR | inspect.CO_ASYNC_GENERATOR | inspect.CO_ITERABLE_COROUTINE
ERRORS = {status: {"model": ErrorResponse} for status in (400, 404, 413, 422, 500, 503, 504)}


@router.post(
    RENDER_PATH,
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
    as_json = metadata or request.headers.get("accept", "").startswith("application/json")
    return await render_reply(body, pool, services, request.scope.get(SCOPE_T0), as_json)


async def render_reply(body: RenderRequest, pool, services, started: float | None, as_json: bool) -> "ReplyResponse":
    """Renders `body` and builds its response (both ways in); raises ApiError like render()."""
    result = await render(body, pool=pool, catalog=services.catalog, settings=services.settings, metrics=services.metrics,
                          started=started, memory=services.reply_memory, metadata_body=as_json)
    try:
        meta = result.metadata
        headers = [(b"server-timing", result.server_timing.encode("latin-1")), (b"cache-control", b"no-store"),
                   (b"x-image-width", str(meta.get("width", body.width)).encode()),
                   (b"x-image-height", str(meta.get("height", body.height)).encode())]
        if meta.get("estimate") is not None:  # the expected RMSE, or why there is none (docs/estimate.md)
            rmse = meta.get("estimated_rmse")
            text = f"{rmse:.3f}" if isinstance(rmse, (int, float)) else str(meta["estimate"])
            headers.append((b"x-estimated-rmse", text.encode("latin-1")))
        if as_json:
            return ReplyResponse(result, metadata_json(result), "application/json", headers)
        return ReplyResponse(result, result.image, result.content_type, headers)
    except BaseException:  # no response to send it: the reply's memory goes back now
        result.release()
        raise


class ReplyResponse(Response):
    """A render's response: its reply memory is released once it is sent, or failed to be (client gone).
    Its headers are given as bytes and its body is the pool's frame as it is (Starlette's Response copies
    nothing either, but encodes a header dict and looks its keys up again on every response)."""

    def __init__(self, result: RenderResult, content: bytes | memoryview, media_type: str,
                 headers: list[tuple[bytes, bytes]]):
        self._result = result
        self.status_code = 200
        self.media_type = media_type
        self.background = None
        self.body = content.cast("B") if isinstance(content, memoryview) and content.format != "B" else content
        self.raw_headers = [*headers, (b"content-length", str(len(self.body)).encode()),
                            (b"content-type", media_type.encode("latin-1"))]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            await send({"type": "http.response.start", "status": 200, "headers": self.raw_headers})
            await send({"type": "http.response.body", "body": self.body})
            if self.background is not None:  # FastAPI attaches its (empty) background tasks to a returned response
                await self.background()
        finally:
            self._result.release()


_ROUTE = next(r for r in router.routes if getattr(r, "endpoint", None) is render_frame)


def metadata_json(result: RenderResult) -> bytes:
    """The RenderJsonResponse body, with the base64 image spliced in as bytes: base64 is plain ASCII, so it
    needs no escaping, and json-encoding it as a string cost ~1 ms per 256x256 frame (4 ms at 512x512)."""
    meta = RenderMetadata.model_validate(result.metadata).model_dump(mode="json")
    head = json.dumps({"metadata": meta}, ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()
    return head[:-1] + b',"image_base64":"' + base64.b64encode(result.image) + b'"}'


class RenderFastPath:
    """POST /render without FastAPI's routing, dependency solving and request objects, for the common request."""

    def __init__(self, app: ASGIApp, services) -> None:
        self.app = app
        self.services = services
        self.served = 0  # requests this path answered itself (the rest went to the route)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (scope["type"] != "http" or scope["path"] != RENDER_PATH or scope["method"] != "POST"
                or scope.get("query_string")):
            await self.app(scope, receive, send)
            return
        content_type = accept = None
        for key, value in scope["headers"]:
            if key == b"content-type" and content_type is None:
                content_type = value
            elif key == b"accept" and accept is None:
                accept = value
        pool = self._pool(scope)
        if content_type is None or content_type.split(b";", 1)[0].strip().lower() != b"application/json" or pool is None:
            await self.app(scope, receive, send)
            return
        messages, raw = await read_body(receive)  # bounded outside, and read once already by JsonDepthMiddleware
        try:  # as FastAPI does: json.loads (Starlette's Request.json), then the body model, in Python mode
            body = RenderRequest.model_validate(json.loads(raw))
        except ValueError:  # not JSON (json.JSONDecodeError), or not valid (pydantic's ValidationError), or not valid: the route answers, with its messages
            await self.app(scope, replaying(messages, receive), send)
            return
        scope["route"] = _ROUTE  # what routing would have set: the request metrics label by its path
        self.served += 1
        as_json = accept is not None and accept.startswith(b"application/json")
        try:
            response = await render_reply(body, pool, self.services, scope.get(SCOPE_T0), as_json)
        except ApiError as e:  # as the app's ApiError handler answers (app/errors.py): counted, then its body
            self.services.metrics.errors.labels(e.code).inc()
            await e.response()(scope, receive, send)
            return
        await response(scope, receive, send)

    def _pool(self, scope: Scope):
        """The pool the route would get: the services' pool, or a test's override of get_pool when it is a plain
        callable without parameters (app.dependency_overrides); None when only the route can resolve it."""
        overrides = scope["app"].dependency_overrides
        if not overrides:
            return self.services.pool
        if get_services in overrides or set(overrides) - {get_pool}:
            return None
        override = overrides.get(get_pool)
        if override is None:
            return self.services.pool
        code = getattr(override, "__code__", None)
        if code is None or code.co_argcount or code.co_kwonlyargcount or code.co_flags & _NOT_PLAIN:
            return None  # parameters to solve, or a coroutine or generator function: FastAPI's business
        return override()
