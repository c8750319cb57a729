# busy_line.py: the order in which REST renders get a place in the pool's queue (settings.max_queue_depth).
#
# Why: a client whose frame has just been served asks again at once, and its request reached the server before
# a refused client's (held settings.busy_answer_delay_s, then refused, then asking again) did, so the served
# clients kept the queue's places and a refused one could be refused on every attempt for seconds
# (tests/e2e/test_loadtest.py caught one of 12 REST clients ignoring Retry-After with no frame in a 3 s run while
# the others got 888). So a render that finds the queue full, or others already waiting, waits in a line (no CPU
# while it waits) at most busy_answer_delay_s, and a place that frees goes to the client that has waited longest
# without a frame: its connection's first refusal since its last admission counts, not this request's arrival.
# First come first served by arrival alone is not enough: a client served just now asks again at the instant a
# place frees and, when the line is longer than the hold, reached the head again just before its deadline on
# every round, while the refused ones, asking again at their deadlines, expired in front of it (measured in
# tests/server/test_busy_line.py: 24 frames to one client, 5 to another, in 1.2 s).
#
# A render given a place holds it (an Admission) from then until its request is in the pool client's queue
# (Supervisor.request calls enqueued()) or it is answered without reaching the pool: between the two it parses
# and validates its body, and without the reservation the next in line would be given the same place.
# `client_of(scope)` is the connection's address: a keep-alive client's requests share it; one that reconnects for
# every request counts from each arrival (first come first served) instead.
# The Admission travels down the request's own task in `current_admission` (a ContextVar: the middleware, the
# route and the supervisor run in that one task), so no layer between them passes it on.
from __future__ import annotations

import asyncio
import bisect
import itertools
from collections import OrderedDict
from contextvars import ContextVar
from typing import Callable, Hashable

QueueFull = Callable[[int], "str | None"]  # Supervisor.queue_full(extra): why the queue has no place beyond `extra`


class Admission:
    """A place in the pool's queue given to one render, held until enqueued() or release().

    `with admission:` around the render makes it the request's `current_admission` and releases it after."""

    def __init__(self, line: "BusyLine") -> None:
        self._line: BusyLine | None = line
        self._token = None

    def __enter__(self) -> "Admission":
        self._token = current_admission.set(self)
        return self

    def __exit__(self, *exc) -> None:
        current_admission.reset(self._token)
        self.release()  # no-op once the supervisor has it in the queue

    def enqueued(self) -> None:
        """The render's request is in the pool's queue: the queue counts it now, the reservation goes."""
        self.release()

    def release(self) -> None:
        line, self._line = self._line, None
        if line is not None:
            line._reserved -= 1
            line.place_freed()


current_admission: ContextVar[Admission | None] = ContextVar("current_admission", default=None)


def client_of(scope) -> Hashable:
    """Who is asking, across its requests: the connection's (host, port), or None when the server gives none."""
    client = scope.get("client")
    return tuple(client) if client else None


class BusyLine:
    def __init__(self, hold_s: float, held_max: int) -> None:
        self.hold_s = hold_s          # settings.busy_answer_delay_s: the longest a render waits for a place
        self.held_max = held_max      # settings.busy_held_max: renders waiting at once; beyond, refused at once
        self._waiters: list[tuple[float, int, asyncio.Event]] = []  # (waiting since, arrival, wake), longest first
        self._arrivals = itertools.count()
        self._reserved = 0            # places given and not yet in the pool's queue
        # client -> when its unanswered wait began (its first refusal since its last place), oldest first; bounded
        self._unserved: OrderedDict[Hashable, float] = OrderedDict()

    @property
    def waiting(self) -> int:
        return len(self._waiters)

    def enter(self, is_full: QueueFull, client: Hashable = None) -> Admission | None:
        """A place now, without waiting: nobody is waiting and the queue has room; else None (call turn())."""
        if self._waiters or is_full(self._reserved) is not None:
            return None
        self._reserved += 1
        if self._unserved:
            self._unserved.pop(client, None)
        return Admission(self)

    async def turn(self, is_full: QueueFull, client: Hashable = None) -> tuple[Admission | None, str | None]:
        """(a place, None) once this render may go to the pool; (None, why) when it is refused. `client` names
        the asker across its requests (the connection: ASGI's scope["client"]); None counts from this arrival."""
        admission = self.enter(is_full, client)
        if admission is not None:
            return admission, None
        loop = asyncio.get_running_loop()
        now = loop.time()
        if self.hold_s <= 0 or len(self._waiters) >= self.held_max:
            self._note_refused(client, now)
            return None, self._why(is_full)
        since = self._unserved.get(client, now) if client is not None else now
        me = (since, next(self._arrivals), asyncio.Event())
        bisect.insort(self._waiters, me, key=lambda w: w[:2])
        self._waiters[0][2].set()  # the first in line looks: a place may be free with nobody told
        try:
            deadline = now + self.hold_s
            while True:
                if self._waiters[0] is me and is_full(self._reserved) is None:
                    self._reserved += 1
                    self._unserved.pop(client, None)
                    return Admission(self), None
                remaining = deadline - loop.time()
                if remaining <= 0:
                    self._note_refused(client, since)
                    return None, self._why(is_full)
                me[2].clear()
                try:
                    await asyncio.wait_for(me[2].wait(), remaining)
                except TimeoutError:
                    pass
        finally:
            was_first = self._waiters[0] is me
            self._waiters.remove(me)
            if was_first:
                self.place_freed()  # the next in line looks: a second place may be free

    def place_freed(self) -> None:
        """A place may have freed (a pool request ended, a reservation went): the first in line looks."""
        if self._waiters:
            self._waiters[0][2].set()

    def _note_refused(self, client: Hashable, since: float) -> None:
        if client is None or client in self._unserved:
            return
        self._unserved[client] = since
        if len(self._unserved) > 4 * max(self.held_max, 1):  # clients that went away: the oldest entry goes
            self._unserved.popitem(last=False)

    def _why(self, is_full: QueueFull) -> str:
        busy = is_full(self._reserved)
        if busy is not None:
            return busy
        return (f"{len(self._waiters)} renders are waiting for a place in the pool's queue "
                f"(each waits at most {self.hold_s:g} s)")
