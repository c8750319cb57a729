# request_metrics.py: counts and times every HTTP request by route template (ASGI middleware).
from __future__ import annotations

import time

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.core.metrics import Metrics

SCOPE_T0 = "shearwater.t0"  # perf_counter() when the request reached the app: Server-Timing `server` starts here


class RequestMetricsMiddleware:
    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = scope[SCOPE_T0] = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            route = scope.get("route")
            path = getattr(route, "path", None) or ("static" if status < 400 else "unmatched")
            self.metrics.child(self.metrics.requests, path, scope["method"], str(status)).inc()
            self.metrics.request_latency.observe(path, time.perf_counter() - t0)
