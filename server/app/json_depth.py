# json_depth.py: the protocol's limit on JSON nesting (x-max-depth in proto/schema/request.json), checked on the
# text before json.loads sees it: Python's json recurses, so a body, WebSocket message or sidecar nested
# 100000 levels deep would end in a RecursionError (a 500, a dropped connection). The pool checks the same
# limit while it parses (protocol.cpp) and names the same field: the top-level key the deep value is under.
#
# Written here rather than taken from a library: the standard json module has no depth limit and the
# parsers that have one (orjson: 1024) fix it themselves; a scan of strings and brackets is all it takes.
from __future__ import annotations

import json
import re

import numpy as np
from starlette.types import ASGIApp, Receive, Scope, Send

from app.core.asgi_body import read_body, replaying
from app.errors import ApiError
from app.request_schema import MAX_DEPTH

# A JSON string (an object key when a colon follows) or a bracket; everything else cannot nest.
_TOKEN = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"(\s*:)?|[\[\]{}]')
_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')
_NOT_BRACKET = bytes(b for b in range(256) if b not in b"[]{}")  # bytes.translate deletes these


class JsonTooDeep(ValueError):
    """Nesting over the limit; `field` is the top-level key the deep value is under (None at the top)."""

    def __init__(self, field: str | None, limit: int):
        self.field = field
        self.message = (f"{field + ': ' if field else ''}nested deeper than {limit} levels "
                        f"(the protocol's limit on JSON nesting)")
        super().__init__(self.message)


def check_depth(data: bytes | str, limit: int = MAX_DEPTH) -> None:
    """Raises JsonTooDeep if `data` nests deeper than `limit` (the outermost object or array is level 1)."""
    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else data
    if raw.count(b"[") + raw.count(b"{") <= limit:  # cannot nest deeper (the common case: two C scans)
        return
    brackets = np.frombuffer(_STRING.sub(b"", raw).translate(None, _NOT_BRACKET), np.uint8)
    if not brackets.size or np.cumsum(np.where((brackets == 0x5B) | (brackets == 0x7B), 1, -1)).max() <= limit:
        return  # the deepest point, without a Python loop; the loop below only names the field
    depth = 0
    key: bytes | None = None  # the top-level key being read
    for m in _TOKEN.finditer(raw):
        token = m.group(0)
        if token[0] == 0x22:  # a string
            if depth == 1 and m.group(1):
                key = token[:token.rindex(b'"') + 1]
        elif token in (b"[", b"{"):
            depth += 1
            if depth > limit:
                raise JsonTooDeep(_key_text(key), limit)
        else:
            depth -= 1


def loads(data: bytes | str, limit: int = MAX_DEPTH):
    """json.loads after the depth check (JsonTooDeep and json's ValueError are both ValueErrors)."""
    check_depth(data, limit)
    return json.loads(data)


def _key_text(key: bytes | None) -> str | None:
    if key is None:
        return None
    try:
        return json.loads(key)
    except ValueError:
        return key[1:-1].decode("utf-8", "replace")


class JsonDepthMiddleware:
    """Checks the nesting of every JSON request body before FastAPI parses it: a 422 naming the field and the
    limit. Bodies are already bounded by BodyLimitMiddleware (settings.max_body_bytes), which runs outside."""

    def __init__(self, app: ASGIApp, services) -> None:
        self.app = app
        self.services = services

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS") or not _is_json(scope):
            await self.app(scope, receive, send)
            return
        try:
            messages, body = await read_body(receive)
            check_depth(body)
        except ApiError as e:  # the body limit, raised from its receive: answered here, outside the routes
            await e.response()(scope, receive, send)
            return
        except JsonTooDeep as e:
            self.services.metrics.errors.labels("invalid_request").inc()
            await ApiError(422, "invalid_request", e.message, field=e.field).response()(scope, receive, send)
            return

        await self.app(scope, replaying(messages, receive), send)


def _is_json(scope: Scope) -> bool:
    for name, value in scope.get("headers", []):
        if name == b"content-type":
            media = value.split(b";", 1)[0].strip().lower()
            return media == b"application/json" or media.endswith(b"+json")
    return False
