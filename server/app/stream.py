# stream.py: one WebSocket viewer: its own view state, coalesced updates, interactive then still frames.
#
# Two tasks per client. The receiver merges every update into the client's state and
# bumps `version` (latest wins: nothing queues). The renderer renders the newest
# version whenever it is idle: at interactive quality (JPEG, scaled, relaxed early
# termination) while the client says it is moving, and once more at full quality when
# the view rests (the client says so, or no update came for settings.ws_rest_ms).
# At most one render per client is in flight, so a slow pool or a slow client never
# builds a backlog: updates that arrive meanwhile replace each other.
#
# Frames are binary messages: a 4-byte big-endian header length, the JSON header
# ({"type": "frame", seq, version, quality, timings_ms, server_ms, ...}), the image.
# Everything else is JSON text: {"type": "error" | "status" | "pong", ...}.
from __future__ import annotations

import asyncio
import json
import logging
import struct
import time
from typing import Any

from fastapi import WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from app import json_depth
from app.errors import ApiError, unavailable, validation_error
from app.models import RenderRequest, StreamUpdate, ViewModel
from app.presets import preset_for
from app.render_service import render
from app.services import Services

log = logging.getLogger("shearwater.stream")

RETRY_S = 0.25  # re-try period while the pool is unavailable


_DRAG_FIELDS = frozenset({"type", "moving", "client_seq", "view"})  # what moves while a client drags


def merged_state(state: RenderRequest, update: StreamUpdate) -> RenderRequest:
    """`state` with the fields `update` sets applied (a view merged field by field); raises ValidationError
    (against RenderRequest) when the result is not a valid request."""
    if update.view is not None and all(getattr(update, name) == getattr(state, name)
                                       for name in update.model_fields_set - _DRAG_FIELDS):
        return _with_view(state, update.view)  # a drag: the viewer and the load test send every field each time
    return _merge_all(state, update)


def _merge_all(state: RenderRequest, update: StreamUpdate) -> RenderRequest:
    """Any update: the state dumped, the update's fields merged in, the whole validated again."""
    fields = update.model_dump(exclude_unset=True, exclude={"type", "moving", "client_seq"})
    merged = state.model_dump()
    if "view" in fields and fields["view"] is not None:
        merged["view"] = {**merged["view"], **update.view.model_dump(exclude_unset=True)}
        fields.pop("view")
    if "quality" in fields and fields["quality"] is not None:
        merged["quality"] = {**merged["quality"], **update.quality.model_dump(exclude_unset=True)}
        fields.pop("quality")
    if "dataset" in fields and "transfer_function" not in fields and fields["dataset"] != state.dataset:
        fields["transfer_function"] = preset_for(fields["dataset"])
    merged.update(fields)
    if isinstance(merged["view"], dict) and merged["view"].get("rotation") is None:  # "view": null is refused below
        merged["view"].pop("rotation", None)
    return RenderRequest.model_validate(merged)


def _with_view(state: RenderRequest, view: ViewModel) -> RenderRequest:
    """The drag (every update of a moving view, up to 60 a second per client): only the view changes. Each of
    its fields was validated in `view` and each of the others in `state`, and RenderRequest has no validator
    across fields, so copying them together is the request the general merge validates, at about half its cost
    (the viewer's drag message: 31 against 54 us; it dumped and validated the whole request, an inline transfer
    function too)."""
    return state.model_copy(update={"view": state.view.model_copy(update=view.model_dump(exclude_unset=True))})


class StreamSession:
    def __init__(self, ws: WebSocket, services: Services, pool: Any):
        self.ws = ws
        self.services = services
        self.settings = services.settings
        self.pool = pool
        name = self.settings.default_dataset
        self.state = RenderRequest(dataset=name, transfer_function=preset_for(name), width=512, height=512)
        self.version = 0              # bumped by every accepted update
        self.moving = False           # the client's last word: dragging or not
        self.updated_at = time.monotonic()
        self.update_times: dict[int, float] = {0: self.updated_at}  # version -> when it arrived (for latency)
        self.changed = asyncio.Event()
        self.seq = 0                  # frames sent
        self.renders_skipped = 0      # updates replaced before they were rendered
        self._last_rendered_version = 0   # version 0 (the defaults) is not rendered: the client speaks first
        self._send_lock = asyncio.Lock()
        self._unavailable_sent = False  # a 503 was reported and no frame came since
        self.client_seq: int | None = None  # the client's number of its latest update

    # --- StreamSession Public Methods
    async def run(self) -> None:
        renderer = asyncio.create_task(self._render_loop(), name="ws-render")
        try:
            await self._receive_loop()
        finally:
            renderer.cancel()
            try:
                await renderer
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - the client is gone anyway
                pass

    # --- Receiving
    async def _receive_loop(self) -> None:
        while True:
            try:
                message = await self.ws.receive()
            except (WebSocketDisconnect, RuntimeError):  # closed under us
                return
            if message["type"] == "websocket.disconnect":
                return
            text = message.get("text")
            if text is None:
                await self._error(400, "invalid_request", None, "messages must be JSON text, not binary")
                continue
            if len(text) > self.settings.ws_max_message_bytes:
                await self._error(400, "invalid_request", None,
                                  f"message of {len(text)} bytes is over the limit of {self.settings.ws_max_message_bytes}")
                continue
            try:
                data = json_depth.loads(text)  # the nesting limit first: json.loads recurses
            except json_depth.JsonTooDeep as e:
                await self._error(422, "invalid_request", e.field, e.message)
                continue
            except ValueError as e:
                await self._error(400, "invalid_request", "body", f"message is not valid JSON ({e})")
                continue
            if isinstance(data, dict) and data.get("type") == "ping":
                await self._send_json({"type": "pong", "t": data.get("t")})
                continue
            await self._apply(data)

    async def _apply(self, data: Any) -> None:
        try:
            update = StreamUpdate.model_validate(data)
        except ValidationError as e:
            err = validation_error(e.errors(), StreamUpdate)
            await self._error(err.status_code, err.code, err.field, err.message)
            return
        try:
            state = merged_state(self.state, update)
        except ValidationError as e:
            err = validation_error(e.errors(), RenderRequest)
            await self._error(err.status_code, err.code, err.field, err.message)
            return
        if self.version != self._last_rendered_version:
            self.renders_skipped += 1
            self.services.metrics.ws_coalesced.inc()
        self.state = state
        self.moving = update.moving
        if update.client_seq is not None:
            self.client_seq = update.client_seq
        self.version += 1
        now = time.monotonic()
        self.updated_at = now
        self.update_times = {self.version: now}
        self.changed.set()

    # --- Rendering
    async def _render_loop(self) -> None:
        still_version = 0  # last version rendered at full quality
        while True:
            self.changed.clear()
            version = self.version
            if version != self._last_rendered_version:
                quality = "interactive" if self.moving else "still"
            elif still_version != version:
                rest_left = self.settings.ws_rest_ms / 1000.0 - (time.monotonic() - self.updated_at)
                if self.moving and rest_left > 0:
                    try:
                        await asyncio.wait_for(self.changed.wait(), rest_left)
                    except asyncio.TimeoutError:
                        pass
                    continue
                quality = "still"
            else:
                await self.changed.wait()
                continue
            ok = await self._render_one(version, quality)
            if ok is None:  # pool unavailable: try again shortly (or sooner with a newer view)
                try:
                    await asyncio.wait_for(self.changed.wait(), RETRY_S)
                except asyncio.TimeoutError:
                    pass
                continue
            self._last_rendered_version = version
            if quality == "still" or not ok:
                still_version = version

    def _frame_request(self, quality: str) -> RenderRequest:
        s = self.state
        if quality == "still":
            return s
        scale = self.settings.ws_interactive_scale
        return s.model_copy(update={
            "width": max(1, round(s.width * scale)), "height": max(1, round(s.height * scale)),
            "format": "jpeg", "jpeg_quality": self.settings.ws_interactive_jpeg_quality,
            "quality": s.quality.model_copy(update={"mode": "interactive",
                                                    "ert": min(s.quality.ert, self.settings.ws_interactive_ert)})})

    async def _render_one(self, version: int, quality: str) -> bool | None:
        """Renders and sends one frame. True: sent; False: a lasting error (sent); None: pool unavailable."""
        req = self._frame_request(quality)
        client_seq = self.client_seq
        t0 = time.monotonic()
        arrived = self.update_times.get(version, t0)
        try:
            if req.dataset not in self.services.loader.resident:
                await self._ensure_loaded(req.dataset)
            result = await self._render_in_turn(req)
        except ApiError as e:
            if e.status_code == 503:
                if not self._unavailable_sent:  # once per outage, not once per retry
                    self._unavailable_sent = True
                    self.services.metrics.errors.labels(e.code).inc()
                    await self._error(503, e.code, e.field, e.message, retry_after=(e.headers or {}).get("Retry-After"),
                                      version=version)
                return None
            self.services.metrics.errors.labels(e.code).inc()
            await self._error(e.status_code, e.code, e.field, e.message, version=version)
            return False
        try:  # from here the reply's memory is released whatever happens (app/core/reply_memory.py)
            self._unavailable_sent = False
            meta = result.metadata
            header = {
                "type": "frame", "seq": self.seq, "version": version, "quality": quality, "client_seq": client_seq,
                "width": meta.get("width", req.width), "height": meta.get("height", req.height),
                "content_type": result.content_type, "dataset": req.dataset, "method": req.method,
                "transfer_function": req.transfer_function if isinstance(req.transfer_function, str) else "inline",
                "view": req.view.model_dump(exclude_none=True), "timings_ms": meta.get("timings_ms") or {},
                "server_ms": meta.get("server_ms") or {}, "partition": meta.get("partition"),
                "repartitioned": meta.get("repartitioned"), "ranks": self.pool.ranks,
                "estimated_rmse": meta.get("estimated_rmse"), "estimate": meta.get("estimate"),
                "quality_used": meta.get("quality_used"), "quality_choice": meta.get("quality_choice"),
                "latency_ms": round((time.monotonic() - arrived) * 1000.0, 3),
                "render_ms": round((time.monotonic() - t0) * 1000.0, 3),
            }
            blob = json.dumps(header).encode()
            async with self._send_lock:
                await self.ws.send_bytes(struct.pack(">I", len(blob)) + blob + result.image)
        finally:
            result.release()
        self.seq += 1
        return True

    async def _render_in_turn(self, req: RenderRequest):
        """render(), after this viewer's turn in the busy line (app/core/busy_line.py) when the pool's queue is
        full: otherwise REST clients waiting in the line took every freed place and a dragging viewer, asking
        again every RETRY_S, got a frame only by chance. A 503 (ApiError) when no place came within the hold."""
        is_full = getattr(self.pool, "queue_full", None)  # the supervisor's; injected pools may lack it
        if is_full is None:
            return await self._render(req)
        admission, busy = await self.services.busy_line.turn(is_full, ("ws", id(self)))
        if admission is None:
            raise unavailable(busy, 1)
        with admission:
            return await self._render(req)

    async def _render(self, req: RenderRequest):
        return await render(req, pool=self.pool, catalog=self.services.catalog, settings=self.settings,
                            metrics=self.services.metrics, source="ws", memory=self.services.reply_memory)

    async def _ensure_loaded(self, name: str) -> None:
        loader = self.services.loader
        if name in loader.resident:
            return
        if await self.services.catalog.find(name) is None:
            return  # render() reports the unknown name
        task = loader.start_load(self.pool, name)
        await self._send_json({"type": "progress", "progress": task.info.model_dump()})
        try:
            await loader.ensure_loaded(self.pool, name)
        except Exception:  # noqa: BLE001 - the render that follows reports the problem
            pass
        await self._send_json({"type": "progress", "progress": task.info.model_dump()})

    # --- Sending
    async def _send_json(self, message: dict[str, Any]) -> None:
        try:
            async with self._send_lock:
                await self.ws.send_text(json.dumps(message))
        except Exception:  # noqa: BLE001 - a closed socket ends the session through the receiver
            pass

    async def _error(self, status: int, code: str, field: str | None, message: str,
                     retry_after: str | None = None, version: int | None = None) -> None:
        body: dict[str, Any] = {"type": "error", "status": status,
                                "error": {"code": code, "field": field, "message": message}}
        if retry_after is not None:
            body["retry_after"] = int(retry_after)
        if version is not None:
            body["version"] = version
        await self._send_json(body)
