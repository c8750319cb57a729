# render.py: POST /render, one frame as an image (or as JSON with the full reply metadata).
#
# Two ways in, one behaviour. The FastAPI route below is what the OpenAPI schema describes and what answers every
# request the lean path leaves to it. RenderFastPath (an ASGI middleware, outermost of the app's: it makes the
# checks of the request metrics, guard, load shedding, body limit and JSON depth layers itself, and hands them
# anything they would refuse) answers the common request itself: POST /render, a JSON body, no query string.
# FastAPI spends about 60% of such a request's server time on routing, dependency solving and its request
# and response objects (a profile with a pool that answers at once); the lean path parses and validates the body
# as FastAPI does (json.loads, then the same pydantic model) and calls the same render(). A body that does not
# validate, or anything unusual (?metadata=true, another content type, a dependency override it cannot honour), is
# handed to the route unchanged, so every error is FastAPI's and the 422 messages are the same.
from __future__ import annotations

import base64
import inspect
import json
import time
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.deps import PoolDep, ServicesDep, get_pool, get_services
from app.core.busy_line import client_of
from app.core.guard import GUARD_HEADERS, GuardMiddleware, picked
from app.core.request_metrics import SCOPE_T0
from app.core.asgi_body import replaying
from app.errors import ApiError
from app.json_depth import check_depth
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
_STATUS = {200: "200"}  # the metrics' status label of the common answer, made once
# The headers the lean path reads in its one pass: the guard's, then its own and the body limit's.
_FAST_SLOTS = {name: slot for slot, name in enumerate(GUARD_HEADERS + (b"content-type", b"accept", b"content-length"))}
_FIRST = frozenset({b"content-type", b"accept"})  # the first one sent, as the route (Starlette) reads them


async def _read_body(receive: Receive, limit: int) -> tuple[list[Message], bytes | None]:
    """The request's messages and its body (asgi_body.read_body), but at most `limit` bytes read: the body is None
    when it grew past the limit or ended in a disconnect (the messages so far are replayed to the layers)."""
    messages: list[Message] = []
    chunks: list[bytes] = []
    size = 0
    while True:
        message = await receive()
        messages.append(message)
        if message["type"] != "http.request":
            return messages, None
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > limit:
            return messages, None
        chunks.append(chunk)
        if not message.get("more_body", False):
            return messages, chunks[0] if len(chunks) == 1 else b"".join(chunks)


def _over(length: bytes | None, limit: int) -> bool:
    """A Content-Length over the body limit, or one that is not a number (BodyLimitMiddleware judges both)."""
    if length is None:
        return False
    try:
        return int(length) > limit
    except ValueError:
        return True


def metadata_json(result: RenderResult) -> bytes:
    """The RenderJsonResponse body, with the base64 image spliced in as bytes: base64 is plain ASCII, so it
    needs no escaping, and json-encoding it as a string cost ~1 ms per 256x256 frame (4 ms at 512x512)."""
    meta = RenderMetadata.model_validate(result.metadata).model_dump(mode="json")
    head = json.dumps({"metadata": meta}, ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()
    return head[:-1] + b',"image_base64":"' + base64.b64encode(result.image) + b'"}'


class RenderFastPath:
    """POST /render without FastAPI's routing, dependency solving and request objects, for the common request; and
    without the five middleware layers between it and the app (request metrics, guard, load shedding, body limit,
    JSON depth), each of which wrapped this request's receive or send or read its body again: it is the outermost
    of them and makes their checks itself, in one pass over the headers. A request any check would refuse, or
    that is not the common kind, goes through those layers unchanged (its body replayed), so every refusal is
    theirs, with their messages, logs and counts."""

    def __init__(self, app: ASGIApp, services) -> None:
        self.app = app
        self.services = services
        self.guard = GuardMiddleware(app, services.settings)  # its refusal() only: the layer behind answers refusals
        self.metrics = services.metrics
        self.served = 0  # requests this path answered itself (the rest went to the layers and the route)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (scope["type"] != "http" or scope["path"] != RENDER_PATH or scope["method"] != "POST"
                or scope.get("query_string")):
            await self.app(scope, receive, send)
            return
        t0 = scope[SCOPE_T0] = time.perf_counter()  # RequestMetricsMiddleware's start, for a request handed on too
        host, origin, auth, cookie, content_type, accept, length = picked(scope["headers"], _FAST_SLOTS, _FIRST)
        services = self.services
        limit = services.settings.max_body_bytes
        pool = self._pool(scope)
        if (content_type is None or content_type.split(b";", 1)[0].strip().lower() != b"application/json"
                or pool is None or self.guard.refusal(scope, host, origin, auth, cookie) is not None
                or _over(length, limit)):
            await self.app(scope, receive, send)
            return
        is_full = getattr(services.pool, "queue_full", None)  # LoadShedMiddleware's test
        if is_full is None:  # an injected pool without a queue: no line
            await self._serve(scope, receive, send, services, pool, t0, accept, limit)
            return
        admission = services.busy_line.enter(is_full, client_of(scope))
        if admission is None:  # no place now: LoadShedMiddleware puts it in the line
            await self.app(scope, receive, send)
            return
        with admission:
            await self._serve(scope, receive, send, services, pool, t0, accept, limit)

    async def _serve(self, scope: Scope, receive: Receive, send: Send, services, pool, t0: float,
                     accept: bytes | None, limit: int) -> None:
        messages, raw = await _read_body(receive, limit)
        try:  # as FastAPI does: json.loads (Starlette's Request.json), then the body model, in Python mode
            if raw is None:
                raise ValueError("cut short, or over the limit: BodyLimitMiddleware's answer")
            check_depth(raw)  # JsonTooDeep is a ValueError: JsonDepthMiddleware's answer
            body = RenderRequest.model_validate(json.loads(raw))
        except ValueError:  # not JSON (json.JSONDecodeError), or not valid (pydantic's ValidationError): the route answers, with its messages
            await self.app(scope, replaying(messages, receive), send)
            return
        scope["route"] = _ROUTE  # what routing would have set
        self.served += 1
        as_json = accept is not None and accept.startswith(b"application/json")
        status = 500  # as RequestMetricsMiddleware counts a request that raised before its answer
        try:
            try:
                response = await render_reply(body, pool, services, t0, as_json)
            except ApiError as e:  # as the app's ApiError handler answers (app/errors.py): counted, then its body
                self.metrics.errors.labels(e.code).inc()
                status = e.status_code
                await e.response()(scope, receive, send)
                return
            status = 200
            await response(scope, receive, send)
        finally:  # RequestMetricsMiddleware's count and latency, under the route's path
            metrics = self.metrics
            metrics.child(metrics.requests, RENDER_PATH, "POST", _STATUS.get(status) or str(status)).inc()
            metrics.request_latency.observe(RENDER_PATH, time.perf_counter() - t0)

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
