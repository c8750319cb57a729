# reply_memory.py: the server's own memory for render replies, counted and bounded.
#
# The pool counts its per-request buffers in its memory limit (swpool --memory-limit-mb);
# the server holds each reply's image too, from the pool's frame until the client has it
# (one 8192x8192 float frame is 1 GiB, and 32 may be outstanding). A render reserves its
# reply's size before it goes to the pool and gives it back once the response is sent (or
# failed): a request that alone needs more than settings.max_reply_memory_bytes is refused
# with 413 naming the limit; one that needs more than is left while others hold it, 503
# with Retry-After (it fits later).
from __future__ import annotations

from dataclasses import dataclass

from app.errors import ApiError, unavailable

# Bytes per pixel of each reply format, at most: 8-bit RGBA for raw and the encoded
# formats (PNG's filter bytes and deflate's stored blocks add under 1%: 4.1), RGBA float.
_BYTES_PER_PIXEL = {"raw": 4.0, "png": 4.1, "jpeg": 4.1, "webp": 4.1, "float": 16.0}
_METADATA_FACTOR = 1.0 + 4.0 / 3.0  # ?metadata=true: the image and its base64 copy in the JSON body


def reply_bytes(width: int, height: int, fmt: str, metadata: bool = False) -> int:
    """What the server holds for one reply of this size and format, at most."""
    n = width * height * _BYTES_PER_PIXEL.get(fmt, 16.0)
    return int(n * (_METADATA_FACTOR if metadata else 1.0)) + 4096  # + the header


@dataclass
class Reservation:
    """Bytes held for one reply; release() gives them back (once; later calls do nothing)."""

    owner: "ReplyMemory"
    nbytes: int
    released: bool = False

    def release(self) -> None:
        if not self.released:
            self.released = True
            self.owner.held -= self.nbytes


class ReplyMemory:
    def __init__(self, limit_bytes: int, retry_after_s: int):
        self.limit = limit_bytes
        self.retry_after_s = retry_after_s
        self.held = 0  # bytes reserved by replies in flight

    def reserve(self, nbytes: int) -> Reservation:
        """Reserves `nbytes` or raises ApiError: 413 when it exceeds the limit alone, 503 while others hold it."""
        if nbytes > self.limit:
            raise ApiError(413, "too_large", f"this reply needs about {nbytes} bytes of server memory, more than "
                           f"settings.max_reply_memory_bytes ({self.limit}); ask for fewer pixels or a smaller format",
                           field="width")
        if self.held + nbytes > self.limit:
            raise unavailable(f"replies in flight hold {self.held} of settings.max_reply_memory_bytes ({self.limit}); "
                              f"this one needs {nbytes} more", self.retry_after_s)
        self.held += nbytes
        return Reservation(self, nbytes)
