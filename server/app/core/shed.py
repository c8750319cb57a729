# shed.py: load shedding for POST /render (ASGI middleware): while the pool's queue is full
# (settings.max_queue_depth), a render waits for a place in core/busy_line.py's line (the longest unserved client first), and
# one that gets none within settings.busy_answer_delay_s is answered 503 + Retry-After, before it costs anything:
# no body parsing, no validation, no routing.
#
# Why the answer is held (asyncio: no CPU) rather than given at once: a client that ignores Retry-After and asks
# again at once otherwise turns every refusal into the next request, and on a machine where the server, the
# clients and the ranks share the cores the refusals eat the ranks' CPU (measured, 64 such clients against 2 ranks
# on 2 cores: 82 good frames/s against 228 with 8 polite clients). Held, each such client costs a few cheap
# refusals per second. At most settings.busy_held_max renders wait at once; beyond that they are refused at once.
from __future__ import annotations

from starlette.types import ASGIApp, Receive, Scope, Send

from app.core.busy_line import client_of, current_admission
from app.errors import unavailable

RENDER_PATH = "/render"


class LoadShedMiddleware:
    def __init__(self, app: ASGIApp, services) -> None:
        self.app = app
        self.services = services

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        is_full = None
        if (scope["type"] == "http" and scope["method"] == "POST" and scope["path"].rstrip("/") == RENDER_PATH
                and current_admission.get() is None):  # RenderFastPath hands on a render it gave a place to
            is_full = getattr(self.services.pool, "queue_full", None)  # the supervisor's; injected pools may lack it
        if is_full is None:
            await self.app(scope, receive, send)
            return
        admission, busy = await self.services.busy_line.turn(is_full, client_of(scope))
        if admission is None:
            self.services.metrics.errors.labels("unavailable").inc()
            await unavailable(busy, 1).response()(scope, receive, send)
            return
        with admission:
            await self.app(scope, receive, send)
