# asgi_body.py: a request body read whole inside an ASGI middleware, then handed on to the app unchanged.
from __future__ import annotations

from starlette.types import Message, Receive


async def read_body(receive: Receive) -> tuple[list[Message], bytes]:
    """The request's messages up to its last body part (or a disconnect), and the body they carry. Bounded by
    BodyLimitMiddleware, which runs outside every middleware that calls this (its receive raises past the limit)."""
    messages: list[Message] = []
    chunks: list[bytes] = []
    while True:
        message = await receive()
        messages.append(message)
        if message["type"] != "http.request":
            break
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            break
    return messages, chunks[0] if len(chunks) == 1 else b"".join(chunks)


def replaying(messages: list[Message], receive: Receive) -> Receive:
    """A receive that gives `messages` again, in order, then what `receive` gives: the app reads the body anew."""
    async def replay() -> Message:
        return messages.pop(0) if messages else await receive()

    return replay
