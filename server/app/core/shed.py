# shed.py: load shedding for POST /render (ASGI middleware): while the pool's queue is full
# (settings.max_queue_depth), a render is answered 503 + Retry-After before it costs anything:
# no body parsing, no validation, no routing.
#
# Why the answer is also held a moment (settings.busy_answer_delay_s, asyncio.sleep: no CPU):
# a client that ignores Retry-After and asks again at once otherwise turns every refusal into
# the next request, and on a machine where the server, the clients and the ranks share the
# cores the refusals eat the ranks' CPU (measured, 64 such clients against 2 ranks on 2 cores:
# 82 good frames/s against 228 with 8 polite clients). Held, each such client costs a few
# cheap refusals per second. At most settings.busy_held_max answers are held at once; beyond
# that they go out at once.
from __future__ import annotations

import asyncio

from starlette.types import ASGIApp, Receive, Scope, Send

from app.errors import unavailable

RENDER_PATH = "/render"


class LoadShedMiddleware:
    def __init__(self, app: ASGIApp, services) -> None:
        self.app = app
        self.services = services
        self.held = 0  # refusals being held right now

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        busy = None
        if scope["type"] == "http" and scope["method"] == "POST" and scope["path"].rstrip("/") == RENDER_PATH:
            is_full = getattr(self.services.pool, "queue_full", None)  # the supervisor's; injected pools may lack it
            busy = is_full() if is_full else None
        if busy is None:
            await self.app(scope, receive, send)
            return
        settings = self.services.settings
        self.services.metrics.errors.labels("unavailable").inc()
        if self.held < settings.busy_held_max and settings.busy_answer_delay_s > 0:
            self.held += 1
            try:
                await asyncio.sleep(settings.busy_answer_delay_s)
            finally:
                self.held -= 1
        await unavailable(busy, 1).response()(scope, receive, send)
