# pool_client.py: the server's ZeroMQ DEALER to one running pool (proto/README.md framing).
#
# One socket carries every outstanding request; a callback on its descriptor matches replies to
# waiters by "id". The pool serves requests in arrival order, one at a time, so the
# oldest outstanding request is the one being served, and it started when the
# previous reply came back (or when it was sent, if later): that is what `stuck`
# measures. A request whose waiter gave up stays outstanding until the pool answers
# it (the late reply is dropped), so the accounting never drifts. Pings are the exception:
# rank 0's socket thread answers them out of turn, even during a long render, so they are
# kept apart and only say the pool is alive (last_reply_at), never that a request ended.
#
# The reply ring (mpi_backend/src/pool/reply_ring.h): rank 0 offers shared memory in its ping replies
# (`reply_ring`); the client maps it once and writes its routing id into the ring's attach table, and from then
# on a reply's image sits in a slot the header names (`ring`): the payload is a view of that slot (the HTTP
# response's send is the one copy), and the slot is released when the last view of it goes. Any reply without `ring` carries its image as frame 2.
from __future__ import annotations

import asyncio
import ctypes
import json
import logging
import mmap
import os
import stat
import struct
import time
import weakref
from dataclasses import dataclass, field
from typing import Any

import zmq
from pydantic_core import from_json, to_json

from app.names import RequestType

log = logging.getLogger("shearwater.pool")

PROTOCOL_VERSION = 1  # proto/README.md
POOL_SECRET_ENV = "SHEARWATER_POOL_SECRET_KEY"      # swpool --curve: rank 0's CURVE secret key (Z85)
CLIENT_PUBLIC_ENV = "SHEARWATER_CLIENT_PUBLIC_KEY"  # swpool --curve: the one client key rank 0 admits

# pyzmq's constants are enum flags, whose & and | run Python code (Flag.__and__, __or__) on every use: a request's
# send and its reply's reads used five of them. Plain ints, made once.
_EVENTS = int(zmq.EVENTS)
_POLLIN = int(zmq.POLLIN)
_NOBLOCK = int(zmq.NOBLOCK)
_SNDMORE_NOBLOCK = int(zmq.SNDMORE) | _NOBLOCK


def header(kind: RequestType, **fields: Any) -> dict[str, Any]:
    """A request header of protocol v1: {"v": 1, "type": kind, ...fields}."""
    return {"v": PROTOCOL_VERSION, "type": kind, **fields}


def encode_header(header: dict[str, Any]) -> bytes:
    """A request header's JSON text, as json.dumps(header, allow_nan=False) gives it (the same values; compact). pydantic-
    core's serializer takes a third of json.dumps' time on a render header; it writes NaN and Infinity as bare
    words, which JSON has not: a text with either goes through json.dumps, which refuses a non-finite float (ValueError)
    and lets those words inside strings pass."""
    text = to_json(header)
    if b"NaN" in text or b"Infinity" in text:
        return json.dumps(header, allow_nan=False, separators=(",", ":")).encode()
    return text


class PoolError(Exception):
    """Base of every pool-side failure the routes turn into an HTTP status."""


class PoolUnavailable(PoolError):
    """The pool is starting, restarting, dead or stuck: 503 with Retry-After."""

    def __init__(self, message: str, retry_after: int = 2):
        super().__init__(message)
        self.retry_after = retry_after


class PoolBusy(PoolUnavailable):
    """Too many requests are outstanding (settings.max_queue_depth): 503, retry soon."""


class PoolTimeout(PoolError):
    """No reply within the caller's time limit: 504."""


class ReplyRingLayout:
    """The ring's shared header (ring_layout in mpi_backend/src/pool/reply_ring.h: the same numbers)."""

    MAGIC = b"SWRING01"
    NONCE_AT = 8          # u64
    SLOTS_AT = 16         # u32
    ENTRIES_AT = 20       # u32
    SLOT_BYTES_AT = 24    # u64
    ENTRY_TABLE = 64      # attach entries: u32 id length (0: free), u32 spare, the routing id
    ENTRY_BYTES = 64
    ENTRY_ID_MAX = 56
    SLOT_TABLE = 64 + 4 * 64  # per slot: u64 written (rank 0) at +0, u64 released (this client) at +32
    SLOT_WORD_BYTES = 64


class ReplyRing:
    """This client's mapping of a pool's reply ring, attached under its routing id."""

    BLOCK_QUANTUM = 64 * 1024  # take()'s view types: lengths rounded up to this

    def __init__(self, mm: mmap.mmap, routing_id: bytes, entry: int):
        L = ReplyRingLayout
        self._mm = mm
        self._words = memoryview(mm).cast("Q")  # aligned 8-byte loads and stores (x86: each one atomic)
        self._u32 = memoryview(mm).cast("I")
        self.slots = self._u32[L.SLOTS_AT // 4]
        self.size = len(mm)
        self.entry = entry
        at = L.ENTRY_TABLE + self.entry * L.ENTRY_BYTES
        self._u32[at // 4] = 0                     # invalid while the id is written
        mm[at + 8:at + 8 + len(routing_id)] = routing_id
        self._u32[at // 4] = len(routing_id)       # attached: rank 0 compares this id with the reply's
        self._routing_id = routing_id
        self.held = 0          # slots whose payload view is still alive
        self._closing = False  # close() asked: unmap when the last view goes

    @classmethod
    def open(cls, offer: dict[str, Any], routing_id: bytes) -> "ReplyRing | None":
        """Maps the offered ring and attaches, or None: not this host (no such path, another file, a wrong nonce), or
        every entry of the attach table taken."""
        L = ReplyRingLayout
        try:
            path, size, nonce = str(offer["path"]), int(offer["bytes"]), int(str(offer["nonce"]), 16)
            if len(routing_id) > L.ENTRY_ID_MAX or size < L.SLOT_TABLE + 48 * L.SLOT_WORD_BYTES or size % 8:
                return None
            fd = os.open(path, os.O_RDWR | os.O_NONBLOCK | os.O_CLOEXEC)
        except (KeyError, TypeError, ValueError, OSError):
            return None
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode) or st.st_size != size:
                return None
            mm = mmap.mmap(fd, size)
        except (OSError, ValueError):
            return None
        finally:
            os.close(fd)
        if mm[:8] != L.MAGIC or struct.unpack_from("<Q", mm, L.NONCE_AT)[0] != nonce:
            mm.close()
            return None
        entries = struct.unpack_from("<I", mm, L.ENTRIES_AT)[0]
        free = [e for e in range(entries) if struct.unpack_from("<I", mm, L.ENTRY_TABLE + e * L.ENTRY_BYTES)[0] == 0]
        if not free:
            # Never another client's entry: rank 0 would take back that client's slots while views of them may
            # still be sending, and a response could carry the next frame's bytes. A full table: bytes as before.
            mm.close()
            return None
        return cls(mm, routing_id, free[0])

    def take(self, ref: dict[str, Any]) -> memoryview | None:
        """The payload the header's `ring` names, as a view of the slot itself (no copy: the HTTP response's send is
        the one copy), or None if the slot does not hold it. The slot is released when the last view of it is
        dropped: rank 0 never writes a slot until then, so the bytes cannot change under the response."""
        L = ReplyRingLayout
        try:
            slot, offset, length, seq = int(ref["slot"]), int(ref["offset"]), int(ref["length"]), int(ref["seq"])
        except (KeyError, TypeError, ValueError):
            return None
        if not (0 <= slot < self.slots and 0 < length and 0 <= offset and offset + length <= self.size and seq > 0):
            return None
        written = (L.SLOT_TABLE + slot * L.SLOT_WORD_BYTES) // 8
        if self._words[written] != seq:  # not what the header says: never serve another frame's bytes
            return None
        # A fresh 1 MiB bytes object per reply cost 0.1-0.8 ms here (its pages faulted in anew): a view instead.
        # The ctypes array is what the views hold; its finalizer, once they are all gone, releases the slot.
        # Its type is one of few (the length rounded up to BLOCK_QUANTUM, or to the mapping's end), the view cut
        # to the length: ctypes makes, and keeps for good, a new array type per length, and every encoded frame
        # has a length of its own (33 us a take here, against 5 us with a type made already).
        room = min(-(-length // self.BLOCK_QUANTUM) * self.BLOCK_QUANTUM, self.size - offset)
        block = (ctypes.c_ubyte * room).from_buffer(self._mm, offset)
        self.held += 1
        weakref.finalize(block, self._release, written + 4, seq)
        return memoryview(block).cast("B")[:length]

    def _release(self, released_word: int, seq: int) -> None:
        self._words[released_word] = seq  # rank 0 may write the slot again
        self.held -= 1
        if self._closing and self.held == 0:
            self._unmap()

    def close(self) -> None:
        """Detaches (rank 0 takes back the slots still held) and unmaps, once no payload view is left."""
        self._closing = True
        if self.held == 0:
            self._unmap()

    def _unmap(self) -> None:
        if self._mm.closed:
            return
        L = ReplyRingLayout
        at = L.ENTRY_TABLE + self.entry * L.ENTRY_BYTES
        if bytes(self._mm[at + 8:at + 8 + len(self._routing_id)]) == self._routing_id:
            self._u32[at // 4] = 0
        self._words.release()
        self._u32.release()
        try:
            self._mm.close()
        except BufferError:  # from the last view's finalizer, which runs before that view lets go of the map:
            pass             # it is unmapped with the mmap object, a moment later


class PoolReplyError(PoolError):
    """The pool answered ok: false; `error` is its {code, field, message}."""

    def __init__(self, error: dict[str, Any], header: dict[str, Any]):
        super().__init__(error.get("message", "pool error"))
        self.error = error
        self.header = header


@dataclass(frozen=True)
class PoolKeys:
    """CURVE key pairs made at start-up: the pool's (rank 0 is the CURVE server) and this server's (the client)."""

    pool_public: bytes
    pool_secret: bytes
    client_public: bytes
    client_secret: bytes

    @classmethod
    def generate(cls) -> "PoolKeys":
        pool_public, pool_secret = zmq.curve_keypair()
        client_public, client_secret = zmq.curve_keypair()
        return cls(pool_public, pool_secret, client_public, client_secret)

    def pool_environment(self) -> dict[str, str]:
        return {POOL_SECRET_ENV: self.pool_secret.decode(), CLIENT_PUBLIC_ENV: self.client_public.decode()}


@dataclass
class PoolReply:
    """One reply: its header, the image (frame 2) if any, and how long the round trip took."""

    header: dict[str, Any]
    payload: bytes | memoryview | None  # the image frame's own bytes, or its reply-ring slot (no copy of a 1 MiB frame)
    round_trip_ms: float       # send to reply, server side
    queue_ms: float            # of which waiting behind earlier requests


@dataclass
class _Outstanding:
    sent_at: float                       # monotonic time of the send
    budget_s: float                      # how long the pool may take serving it before it counts as stuck
    kind: str                            # request type, for messages
    future: asyncio.Future | None = None  # None once the waiter gave up
    served_from: float | None = None     # when the pool (probably) started on it
    extra: dict = field(default_factory=dict)


class PoolClient:
    """A DEALER connected to one pool generation. Not reused across restarts."""

    def __init__(self, context: zmq.Context, endpoint: str, generation: int, curve: PoolKeys | None = None,
                 reply_ring: bool = True):
        self.endpoint = endpoint
        self.generation = generation
        self._context = context
        self._curve = curve
        self._socket: zmq.Socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._fd: int | None = None                 # the socket's ZMQ_FD, watched by the loop while open
        self._pending: dict[str, _Outstanding] = {}  # id -> request, in send order
        self._pings: dict[str, _Outstanding] = {}    # id -> ping: answered out of turn, by rank 0's socket thread
        self._last_served_at: float | None = None   # monotonic time of the latest reply to a queued request
        self._counter = 0
        self._closed: PoolUnavailable | None = None
        self.last_reply_at: float | None = None    # monotonic time of the latest reply
        self.replies = 0
        self._want_ring = reply_ring                # attach to the reply ring a ping reply offers
        self.ring: ReplyRing | None = None          # the pool's reply ring, once attached
        self.routing_id = b"sw" + os.urandom(8).hex().encode()  # ours, not the ROUTER's: the ring's attach table names it
        self.ring_replies = 0                       # replies whose image came through the ring

    # --- PoolClient Public Methods
    def open(self) -> None:
        """Connects and starts reading replies (call it inside the event loop that will use the client)."""
        # A plain socket, read from a callback on its file descriptor, not a zmq.asyncio one: that made a future
        # per send and per receive and woke a reader task that woke the waiter, 0.3-0.4 ms of the server's time
        # per request on this host (tests/server/test_pool_client.py checks the descriptor rules below).
        sock = zmq.Socket(self._context, zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.ROUTING_ID, self.routing_id)
        if self._curve is not None:  # rank 0 is the CURVE server and admits this key only
            sock.curve_serverkey = self._curve.pool_public
            sock.curve_publickey = self._curve.client_public
            sock.curve_secretkey = self._curve.client_secret
        sock.connect(self.endpoint)
        self._socket = sock
        self._loop = asyncio.get_running_loop()
        self._fd = sock.getsockopt(zmq.FD)
        self._loop.add_reader(self._fd, self._drain)

    @property
    def outstanding(self) -> int:
        """Requests waiting for the pool in its queue (pings, answered out of turn, are not counted)."""
        return len(self._pending)

    def next_id(self) -> str:
        self._counter += 1
        return f"g{self.generation}-{self._counter}"

    async def request(self, header: dict[str, Any], timeout_s: float, budget_s: float) -> PoolReply:
        """Sends `header` (an id is added if missing) and waits for its reply at most timeout_s.
        Raises PoolReplyError for ok: false, PoolTimeout, or PoolUnavailable if the client closes."""
        if self._closed is not None:
            raise self._closed
        if self._socket is None:
            raise PoolUnavailable("the pool connection is not open")
        header = dict(header)
        request_id = header.setdefault("id", self.next_id())
        request_id = str(request_id)
        entry = _Outstanding(sent_at=time.monotonic(), budget_s=budget_s, kind=str(header.get("type")),
                             future=self._loop.create_future())
        queue = self._pings if entry.kind == "ping" else self._pending
        queue[request_id] = entry
        frames = [b"", encode_header(header)]
        sent = False
        try:
            # asyncio.timeout around the send and the future itself, not wait_for(shield(...)): one timer for the
            # request. A future cancelled by the timeout counts as given up (done), so its late reply is dropped.
            async with asyncio.timeout(timeout_s):
                await self._send(frames, entry)
                sent = True
                return await entry.future
        except TimeoutError:
            self._give_up(queue, request_id, entry, sent)
            raise PoolTimeout(f"the pool did not answer the {entry.kind} request within {timeout_s:g} s") from None
        except zmq.ZMQError as e:  # socket closed under us
            queue.pop(request_id, None)
            raise PoolUnavailable(f"cannot send to the pool: {e}") from e
        except asyncio.CancelledError:
            self._give_up(queue, request_id, entry, sent)
            raise

    @staticmethod
    def _give_up(queue: dict[str, _Outstanding], request_id: str, entry: _Outstanding, sent: bool) -> None:
        """The waiter leaves: a request the pool has stays outstanding (its reply is dropped); one never sent goes."""
        entry.future = None
        if not sent:
            queue.pop(request_id, None)

    async def _send(self, frames: list[bytes], entry: _Outstanding) -> None:
        """Sends without blocking the loop. A DEALER queues a message up to its high-water mark (1000; the server
        keeps at most settings.max_queue_depth outstanding), so the first try sends; while it may not, this tries
        again every millisecond (the request's timeout bounds it)."""
        while True:
            if self._socket is None:
                raise self._closed or PoolUnavailable("the pool connection is closed")
            entry.sent_at = time.monotonic()
            try:  # send_multipart's two sends, without its checks and its flag arithmetic per frame
                self._socket.send(frames[0], _SNDMORE_NOBLOCK)
                self._socket.send(frames[1], _NOBLOCK)
                break
            except zmq.Again:
                await asyncio.sleep(0.001)
        # A send may take in the notice of a reply that arrived meanwhile, which leaves the descriptor quiet with a
        # message waiting (ZMQ_FD signals edges of the socket's state): look, and read it on the loop's next turn.
        if self._socket.getsockopt(_EVENTS) & _POLLIN:
            self._loop.call_soon(self._drain)

    def stuck(self, now: float | None = None) -> str | None:
        """Why the pool looks stuck, or None: the request it is serving has run over its budget."""
        if not self._pending:
            return None
        now = time.monotonic() if now is None else now
        oldest = next(iter(self._pending.values()))
        started = max(oldest.sent_at, self._last_served_at or 0.0)
        if now - started > oldest.budget_s:
            return (f"the pool has been serving a {oldest.kind} request for {now - started:.1f} s "
                    f"(limit {oldest.budget_s:g} s) without replying")
        return None

    def close(self, reason: PoolUnavailable) -> None:
        """Fails every waiter with `reason` and closes the socket."""
        if self._closed is None:
            self._closed = reason
        for entry in [*self._pending.values(), *self._pings.values()]:
            if entry.future is not None and not entry.future.done():
                entry.future.set_exception(reason)
                entry.future.exception()  # mark retrieved: a waiter that left must not log "never retrieved"
        self._pending.clear()
        self._pings.clear()
        self._stop_reading()
        if self._socket is not None:
            self._socket.close(linger=0)
            self._socket = None
        if self.ring is not None:
            self.ring.close()
            self.ring = None

    # --- Reading
    def _drain(self) -> None:
        """Every reply waiting on the socket, dispatched; the loop calls this when the descriptor signals."""
        sock = self._socket
        if sock is None:
            return
        try:
            # ZMQ_EVENTS, not a receive until zmq.Again: raising that exception cost more than the look (and the
            # look, like the receive, takes in the socket's notices, so the descriptor is quiet when it says none).
            while sock.getsockopt(_EVENTS) & _POLLIN:
                # copy=False: the image frame is handed on as a view of ZeroMQ's message (pyzmq still
                # copies frames under its copy_threshold, the header among them).
                frames = sock.recv_multipart(_NOBLOCK, copy=False)
                # The header frames as bytes, the image (the last of [empty, header, image]) as a view.
                self._dispatch([f.buffer if n == 2 else f.bytes for n, f in enumerate(frames)])
        except zmq.Again:
            pass
        except zmq.ZMQError as e:
            if self._closed is None:
                log.warning("pool reader stopped: %s", e)
            self._stop_reading()

    def _stop_reading(self) -> None:
        if self._fd is not None and self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(self._fd)
        self._fd = None

    def _dispatch(self, frames: list[bytes | memoryview]) -> None:
        now = time.monotonic()
        if frames and frames[0] == b"":
            frames = frames[1:]
        if not frames:
            log.warning("pool sent an empty message")
            return
        try:
            header = from_json(frames[0])  # pydantic-core's parser: half json.loads' time on a 1.5 KB render reply
            if not isinstance(header, dict):
                raise ValueError("header is not an object")
        except ValueError as e:
            log.warning("pool sent a malformed reply header (%s): %.200r", e, frames[0])
            return
        payload = frames[1] if len(frames) > 1 else None
        ring_ref = header.pop("ring", None)
        if ring_ref is not None:  # the image is in the reply ring; take it (and free its slot) even if nobody waits
            payload = self.ring.take(ring_ref) if self.ring is not None else None
            if payload is None:
                log.warning("pool reply %r named a reply-ring slot that does not hold it", header.get("id"))
                header = {**header, "ok": False, "error": {"code": "internal", "field": None,
                                                           "message": "the reply's image was lost in the reply ring"}}
            else:
                self.ring_replies += 1
        offer = header.pop("reply_ring", None)
        if offer is not None and self._want_ring and self.ring is None and isinstance(offer, dict):
            self.ring = ReplyRing.open(offer, self.routing_id)
            self._want_ring = self.ring is not None  # not this host: ask no more
        self.last_reply_at = now
        self.replies += 1
        request_id = header.get("id")
        key = str(request_id) if request_id is not None else next(iter(self._pending), None)  # no id: in order
        entry = self._pings.pop(key, None) if key is not None else None
        in_turn = entry is None
        if in_turn:
            entry = self._pending.pop(key, None) if key is not None else None
            self._last_served_at = now
        if entry is None:
            log.info("dropping a reply for unknown request id %r", request_id)
            return
        if entry.future is None or entry.future.done():
            return  # the waiter gave up
        round_trip = (now - entry.sent_at) * 1000.0
        served_from = max(entry.sent_at, entry.served_from or 0.0)  # it waited behind the replies before it
        queue_ms = (served_from - entry.sent_at) * 1000.0
        if header.get("ok") is False:
            entry.future.set_exception(PoolReplyError(header.get("error") or {}, header))
        else:
            entry.future.set_result(PoolReply(header=header, payload=payload, round_trip_ms=round_trip, queue_ms=queue_ms))
        # The next request in line starts now.
        nxt = next(iter(self._pending.values()), None) if in_turn else None
        if nxt is not None:
            nxt.served_from = now
