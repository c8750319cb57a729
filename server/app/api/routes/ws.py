# ws.py: WebSocket /ws, the viewer's stream (protocol in app/stream.py).
from __future__ import annotations

from fastapi import APIRouter, WebSocket

from app.api.deps import PoolDep, ServicesDep
from app.stream import StreamSession

router = APIRouter(tags=["render"])


@router.websocket("/ws")
async def stream(ws: WebSocket, services: ServicesDep, pool: PoolDep) -> None:
    limit = services.settings.ws_max_clients
    if len(services.streams) >= limit:
        # Accepted, then closed, so that the viewer learns why: a close before the accept is an HTTP 403 to
        # the handshake (ASGI), which carries no reason. 1013: try again later.
        await ws.accept()
        await ws.close(code=1013, reason=f"too many viewers: ws_max_clients is {limit}; try again later")
        return
    await ws.accept()
    session = StreamSession(ws, services, pool)
    services.streams.add(session)
    services.metrics.ws_clients.set(len(services.streams))
    try:
        await session.run()
    finally:
        services.streams.discard(session)
        services.metrics.ws_clients.set(len(services.streams))
