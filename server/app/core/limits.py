# limits.py: request body limits (ASGI middleware): settings.max_upload_bytes for POST /datasets,
# settings.max_body_bytes for every other body. An upload also reports its receive progress.
#
# A Content-Length over the limit is refused before the body is read; a body that
# grows past it (chunked transfer) is cut off by an ApiError raised from `receive`,
# which FastAPI re-raises from its body parsing, so the answer is the usual 413 body.
from __future__ import annotations

import re

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.errors import ApiError

PROGRESS_ID_RE = re.compile(r"^[A-Za-z0-9_-]{8,40}$")  # X-Progress-Id a client may choose for its upload
UPLOAD_PATH = "/datasets"
SCOPE_PROGRESS = "shearwater.upload_progress"       # scope key of the upload's ProgressTask


def _too_large(limit: int, size: int | None, setting: str, upload: bool) -> ApiError:
    what = "the upload" if upload else "the request body"
    got = f", got {size} bytes" if size is not None else ""
    return ApiError(413, "too_large", f"{what} must be at most {limit} bytes (settings.{setting}){got}",
                    field="file" if upload else "body")


class BodyLimitMiddleware:
    def __init__(self, app: ASGIApp, services) -> None:
        self.app = app
        self.services = services

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        settings = self.services.settings
        upload = scope["method"] == "POST" and scope["path"].rstrip("/") == UPLOAD_PATH
        limit = settings.max_upload_bytes if upload else settings.max_body_bytes
        setting = "max_upload_bytes" if upload else "max_body_bytes"
        content_length = progress_id = None  # the two headers read here (ASGI names them in lower case)
        for key, value in scope.get("headers", ()):
            if key == b"content-length":
                content_length = value
            elif key == b"x-progress-id":
                progress_id = value
        try:
            length = int(content_length) if content_length is not None else None
        except ValueError:
            length = None
        if length is not None and length > limit:
            self.services.metrics.errors.labels("too_large").inc()
            if upload:
                self.services.metrics.uploads.labels("too_large").inc()
            await _drain_and_answer(_too_large(limit, length, setting, upload), scope, receive, send)
            return
        task = None
        if upload:
            wanted = progress_id.decode("latin-1") if progress_id is not None else None
            task = self.services.progress.start(
                "upload", "receiving an upload", "receiving", 0.0,
                task_id=wanted if wanted and PROGRESS_ID_RE.match(wanted) else None)
            scope[SCOPE_PROGRESS] = task
        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    if task is not None:
                        task.fail(f"the upload is larger than {limit} bytes")
                    raise _too_large(limit, None, setting, upload)
                if task is not None:
                    task.update("receiving", 0.5 * received / length if length else None,
                                f"{received} bytes received" + (f" of {length}" if length else ""))
            return message

        try:
            await self.app(scope, limited_receive, send)
        finally:
            if task is not None and task.info.state == "running":
                task.fail("the upload ended without being stored")


async def _drain_and_answer(error: ApiError, scope: Scope, receive: Receive, send: Send) -> None:
    """Answers at once; the body is not read (the client may see the connection close)."""
    await error.response()(scope, receive, send)
