# render_service.py: one render, from a checked RenderRequest to the image and its timings.
#
# Shared by POST /render and the WebSocket stream. The server checks what it can
# know without the pool (data set and preset names, grid against the rank count,
# pixel budget) and maps every pool outcome to one HTTP status.
from __future__ import annotations

import asyncio
import contextlib
import time
from dataclasses import dataclass
from typing import Any

from app.catalog import DatasetCatalog
from app.core.metrics import STAGES, Metrics
from app.core.reply_memory import ReplyMemory, Reservation, reply_bytes
from app.core.settings import Settings
from app.errors import ApiError, from_pool_error, unavailable
from app.models import RenderRequest
from app.pool_client import PoolReplyError, PoolTimeout, PoolUnavailable
from app.pool_service import PoolService
from app.presets import PRESET_NAMES, unknown_preset_message


@dataclass
class RenderResult:
    image: bytes | memoryview  # the pool's image frame, not copied
    content_type: str
    metadata: dict[str, Any]   # the pool's reply header plus server_ms
    server_timing: str         # Server-Timing header value
    reservation: Reservation | None = None  # the reply's server memory: release() once the client has it

    def release(self) -> None:
        if self.reservation is not None:
            self.reservation.release()


def server_timing(timings: dict[str, Any], server_ms: dict[str, float]) -> str:
    """`render;dur=1.2, warp;dur=0.3, ...`: the pool's stages, then the server's queue / pool / server."""
    parts = []
    for stage in STAGES:
        value = timings.get(stage)
        if isinstance(value, (int, float)):
            parts.append(f'{stage};dur={value:.3f}')
    for name, desc in (("queue", "waiting behind other requests"), ("pool", "round trip to the pool"),
                       ("server", "whole request in the server")):
        if name in server_ms:
            parts.append(f'{name};dur={server_ms[name]:.3f};desc="{desc}"')
    return ", ".join(parts)


def batch_entry(header: dict[str, Any]) -> str | None:
    """The Server-Timing entry of a frame rank-parallel batches rendered: `batch;desc="2/1"` (frames in its
    batch / the rank that rendered it, pool/frame_batch.h); None for a frame all ranks rendered together."""
    batch = header.get("batch")
    if not isinstance(batch, dict) or not isinstance(batch.get("frames"), int) or not isinstance(batch.get("slot"), int):
        return None
    return f'batch;desc="{batch["frames"]}/{batch["slot"]}"'


def estimate_entry(header: dict[str, Any]) -> str | None:
    """The Server-Timing entry of the pool's error estimate: `est-rmse;desc="2.310"` (expected RMSE, 0..255), or
    `est-rmse;desc="pending"` (or unsupported, failed) while there is no number; None from a pool without estimates."""
    status = header.get("estimate")
    if not isinstance(status, str):
        return None
    rmse = header.get("estimated_rmse")
    return f'est-rmse;desc="{rmse:.3f}"' if isinstance(rmse, (int, float)) else f'est-rmse;desc="{status}"'


async def check_request(req: RenderRequest, pool: PoolService, catalog: DatasetCatalog, settings: Settings) -> None:
    """What the server can tell without the pool; raises ApiError naming the field."""
    if req.width * req.height > settings.max_pixels:
        raise ApiError(422, "invalid_request", f"width * height must be <= {settings.max_pixels} pixels "
                       f"(settings.max_pixels), got {req.width} * {req.height} = {req.width * req.height}", field="width")
    if not await catalog.exists(req.dataset):
        raise ApiError(404, "not_found", f'unknown data set "{req.dataset}" (GET /datasets lists them)', field="dataset")
    if isinstance(req.transfer_function, str) and req.transfer_function not in PRESET_NAMES:
        raise ApiError(404, "not_found", unknown_preset_message(req.transfer_function), field="transfer_function")
    ranks = pool.ranks
    if req.grid is not None and ranks:
        if req.grid[0] * req.grid[1] != ranks:
            raise ApiError(422, "invalid_request", f"grid {req.grid} has {req.grid[0] * req.grid[1]} cells but the "
                           f"pool has {ranks} ranks; Pv * Ph must equal the rank count", field="grid")


async def render(req: RenderRequest, *, pool: PoolService, catalog: DatasetCatalog, settings: Settings,
                 metrics: Metrics, source: str = "http", started: float | None = None,
                 memory: ReplyMemory | None = None, metadata_body: bool = False) -> RenderResult:
    """Renders one frame; raises ApiError (4xx, 5xx, 503 with Retry-After) on every failure.
    `started` (perf_counter) is when the request reached the server, so that `server` in Server-Timing
    covers body parsing and validation too; by default, now. With `memory`, the reply's size is reserved
    before the pool renders it (413 / 503 when it does not fit) and the caller releases it once sent."""
    t0 = time.perf_counter() if started is None else started
    await check_request(req, pool, catalog, settings)
    reservation = memory.reserve(reply_bytes(req.width, req.height, req.format, metadata_body)) if memory else None
    try:
        return await _render_reserved(req, pool, settings, metrics, source, t0, reservation)
    except BaseException:
        if reservation is not None:
            reservation.release()
        raise


async def _render_reserved(req: RenderRequest, pool: PoolService, settings: Settings, metrics: Metrics, source: str,
                           t0: float, reservation: Reservation | None) -> RenderResult:
    header = req.to_wire(request_id="")
    header.pop("id")  # the pool client numbers its requests
    try:
        # A last-resort timer (never hang), but not around the supervisor: its client's own timer is the one needed.
        last_resort = (contextlib.nullcontext() if getattr(pool, "times_out_itself", False)
                       else asyncio.timeout(settings.request_timeout_s + 0.5))
        async with last_resort:
            reply = await pool.request(header, timeout_s=settings.request_timeout_s)
    except PoolReplyError as e:
        raise from_pool_error(e.error, req.dataset) from None
    except PoolUnavailable as e:
        raise unavailable(str(e), e.retry_after) from None
    except (PoolTimeout, TimeoutError) as e:
        raise ApiError(504, "timeout", str(e) or f"the pool did not answer within {settings.request_timeout_s:g} s") from None
    if reply.payload is None:
        raise ApiError(500, "internal", "the pool's render reply carried no image")
    total_ms = (time.perf_counter() - t0) * 1000.0
    server_ms = {"queue": round(reply.queue_ms, 3), "pool": round(reply.round_trip_ms, 3), "server": round(total_ms, 3)}
    metadata = dict(reply.header)
    metadata["server_ms"] = server_ms
    metrics.observe_render(source, req.quality.mode, reply.header, reply.queue_ms, reply.round_trip_ms)
    content_type = str(reply.header.get("content_type") or _content_type(req.format))
    timing = server_timing(reply.header.get("timings_ms") or {}, server_ms)
    for entry in (batch_entry(reply.header), estimate_entry(reply.header)):
        if entry is not None:
            timing += ", " + entry
    return RenderResult(image=reply.payload, content_type=content_type, metadata=metadata, server_timing=timing,
                        reservation=reservation)


def _content_type(fmt: str) -> str:
    return {"png": "image/png", "jpeg": "image/jpeg"}.get(fmt, "application/octet-stream")
