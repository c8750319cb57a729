# test_busy_line.py: the line in which REST renders wait for a place in the pool's queue (app/core/busy_line.py):
# in arrival order, except that a client refused before goes ahead of those served since; a place given is held
# until the supervisor queues the request; a refusal after the hold names the limit; and through the app, clients
# that ignore Retry-After against a queue of one place get frames in turn (before the line, whoever had just been
# served took the freed place again; first come first served alone still gave one client 24 frames, another 5).
from __future__ import annotations

import asyncio
import json
import time

import httpx
import pytest

from app.core.busy_line import BusyLine, current_admission
from app.main import create_app
from app.pool_client import PoolBusy
from tests.conftest import FakePool, test_settings


class Queue:
    """The supervisor's queue reduced to its count: `places` requests at once, queue_full(extra) as it answers."""

    def __init__(self, places: int) -> None:
        self.places = places
        self.outstanding = 0

    def queue_full(self, extra: int = 0) -> str | None:
        if self.outstanding + extra < self.places:
            return None
        return f"{self.outstanding + extra} requests are already waiting for the pool (limit {self.places})"


async def test_places_go_in_arrival_order_and_a_newcomer_waits_behind():
    queue, line = Queue(1), BusyLine(hold_s=5.0, held_max=100)
    queue.outstanding = 1
    order: list[str] = []

    async def render(name: str):
        admission, why = await line.turn(queue.queue_full)
        assert why is None and admission is not None
        order.append(name)
        admission.enqueued()  # now in the queue
        queue.outstanding += 1

    tasks = []
    for name in ("a", "b", "c"):
        tasks.append(asyncio.create_task(render(name)))
        await asyncio.sleep(0.01)
    assert line.waiting == 3 and order == []
    for expected in (["a"], ["a", "b"]):
        queue.outstanding -= 1                    # a request leaves the pool's queue
        line.place_freed()
        await asyncio.sleep(0.01)
        assert order == expected
        queue.outstanding -= 1                    # a place free, but others wait: a newcomer goes behind them
        assert line.enter(queue.queue_full) is None
        queue.outstanding += 1
    queue.outstanding -= 1
    line.place_freed()
    await asyncio.gather(*tasks)
    assert order == ["a", "b", "c"] and line.waiting == 0


async def test_a_client_refused_before_goes_ahead_of_one_served_since():
    queue, line = Queue(1), BusyLine(hold_s=0.05, held_max=100)
    queue.outstanding = 1
    admission, why = await line.turn(queue.queue_full, client="refused")
    assert admission is None and "limit 1" in why            # waited 50 ms, no place
    served = asyncio.create_task(line.turn(queue.queue_full, client="served"))
    await asyncio.sleep(0.005)
    again = asyncio.create_task(line.turn(queue.queue_full, client="refused"))  # asks again, after "served"
    await asyncio.sleep(0.005)
    queue.outstanding = 0
    line.place_freed()
    await asyncio.sleep(0.005)
    assert again.done() and not served.done()                 # the place went to the one refused before
    admission, why = again.result()
    assert admission is not None and why is None
    admission.enqueued()
    queue.outstanding = 1
    assert (await served)[0] is None                          # and the other waits its turn (refused here)
    queue.outstanding = 0
    assert (await line.turn(queue.queue_full, client="refused"))[0] is not None  # served: no longer ahead


async def test_a_place_given_is_held_until_the_request_is_queued():
    queue, line = Queue(1), BusyLine(hold_s=5.0, held_max=100)
    first = line.enter(queue.queue_full)
    assert first is not None
    second = asyncio.create_task(line.turn(queue.queue_full))
    await asyncio.sleep(0.02)
    assert not second.done()                      # the queue is empty, but its one place is given
    first.release()                               # answered without reaching the pool (a 422, say)
    admission, why = await asyncio.wait_for(second, 1.0)
    assert admission is not None and why is None
    admission.enqueued()
    admission.release()                           # a second release changes nothing
    assert line.enter(queue.queue_full) is not None


async def test_no_place_within_the_hold_is_a_refusal_naming_the_limit():
    queue, line = Queue(2), BusyLine(hold_s=0.1, held_max=1)
    queue.outstanding = 2
    t0 = time.monotonic()
    waiter = asyncio.create_task(line.turn(queue.queue_full))
    await asyncio.sleep(0.01)
    admission, why = await line.turn(queue.queue_full)  # held_max reached: refused at once
    assert admission is None and "limit 2" in why and time.monotonic() - t0 < 0.08
    admission, why = await waiter
    assert admission is None and why == "2 requests are already waiting for the pool (limit 2)"
    assert time.monotonic() - t0 >= 0.1 and line.waiting == 0


async def test_clients_that_ignore_retry_after_are_served_in_turn():
    """12 clients asking again at once after every answer, a queue of 2 places, 4 ms a frame, waits of 10 ms
    (shorter than the line): every client is served about as often, and none is refused many times in a row."""
    queue, line = Queue(2), BusyLine(hold_s=0.01, held_max=1024)
    served = [0] * 12
    longest_refused_run = [0] * 12

    async def client(i: int, until: float):
        run = 0
        while time.monotonic() < until:
            admission, why = await line.turn(queue.queue_full, client=i)
            if admission is None:
                run += 1
                longest_refused_run[i] = max(longest_refused_run[i], run)
                continue
            run = 0
            admission.enqueued()
            queue.outstanding += 1
            try:
                await asyncio.sleep(0.004)
            finally:
                queue.outstanding -= 1
                line.place_freed()
            served[i] += 1

    until = time.monotonic() + 1.0
    await asyncio.gather(*(client(i, until) for i in range(12)))
    assert min(served) > 0, served
    assert min(served) >= 0.6 * max(served), served
    assert max(longest_refused_run) <= 8, longest_refused_run  # 2 on a quiet host, 4 seen in CI


class QueuedPool(FakePool):
    """The FakePool behind a queue of `places`, freeing each place as the supervisor does (on_place_freed)."""

    def __init__(self, places: int, delay: float) -> None:
        super().__init__(delay=delay)
        self.queue = Queue(places)
        self.on_place_freed: list = []

    def queue_full(self, extra: int = 0) -> str | None:
        return self.queue.queue_full(extra)

    async def request(self, header, *, timeout_s=None, budget_s=None):
        if (busy := self.queue_full()) is not None:
            raise PoolBusy(busy, 1)
        if (admission := current_admission.get()) is not None:
            admission.enqueued()
        self.queue.outstanding += 1
        try:
            return await super().request(header, timeout_s=timeout_s, budget_s=budget_s)
        finally:
            self.queue.outstanding -= 1
            for hook in self.on_place_freed:
                hook()


@pytest.mark.parametrize("fast_path", [True, False], ids=["fast-path", "route"])
async def test_through_the_app_every_client_gets_frames(tmp_path, fast_path):
    """8 REST clients ignoring Retry-After against one place (10 ms a frame), for 1.2 s: each gets frames,
    the refusals are 503 with Retry-After, and nothing else fails."""
    app = create_app(test_settings(tmp_path, busy_answer_delay_s=0.04))
    services = app.state.services
    pool = QueuedPool(places=1, delay=0.01)
    pool.on_place_freed.append(services.busy_line.place_freed)
    services.pool = pool
    frames, refused, other = [0] * 8, [0] * 8, []
    query = "" if fast_path else "?metadata=false"  # a query string sends the render through the route
    body = {"dataset": "cthead", "width": 16, "height": 16, "format": "raw"}

    async def client(i: int, http: httpx.AsyncClient, until: float):
        while time.monotonic() < until:
            r = await http.post("/render" + query, json=body)
            if r.status_code == 200:
                frames[i] += 1
            elif r.status_code == 503 and r.headers.get("retry-after") == "1":
                refused[i] += 1
            else:
                other.append((r.status_code, r.text[:200]))

    https = [httpx.AsyncClient(transport=httpx.ASGITransport(app=app, client=("127.0.0.1", 40000 + i)),
                               base_url="http://testserver") for i in range(8)]  # a connection each
    until = time.monotonic() + 1.2
    await asyncio.gather(*(client(i, http, until) for i, http in enumerate(https)))
    for http in https:
        await http.aclose()
    assert other == []
    assert sum(refused) > 0, refused              # the queue was full and some waited longer than 40 ms
    assert min(frames) > 0, (frames, refused)
    assert min(frames) >= 0.6 * max(frames), (frames, refused)
    assert pool.queue.outstanding == 0 and services.busy_line.waiting == 0


async def test_a_viewer_dragging_beside_a_rest_storm_gets_its_share(tmp_path):
    """6 REST clients ignoring Retry-After and one WebSocket viewer dragging (an update every 20 ms) against one
    place (10 ms a frame), for 1.5 s: the viewer's renders wait in the same line and it gets about a client's
    share of the frames (before, it asked again every 0.25 s or on its next update and found the place taken)."""
    app = create_app(test_settings(tmp_path, busy_answer_delay_s=0.1))
    services = app.state.services
    pool = QueuedPool(places=1, delay=0.01)
    pool.on_place_freed.append(services.busy_line.place_freed)
    services.pool = pool
    rest_frames, ws_frames, other = [0] * 6, [], []
    body = {"dataset": "cthead", "width": 16, "height": 16, "format": "raw"}
    until = time.monotonic() + 1.5

    async def rest(i: int, http: httpx.AsyncClient):
        while time.monotonic() < until:
            r = await http.post("/render", json=body)
            if r.status_code == 200:
                rest_frames[i] += 1
            elif r.status_code != 503:
                other.append((r.status_code, r.text[:200]))

    async def viewer():
        inbox: asyncio.Queue = asyncio.Queue()
        accepted = asyncio.Event()

        async def send(message):
            if message["type"] == "websocket.accept":
                accepted.set()
            elif message["type"] == "websocket.send" and message.get("bytes"):
                ws_frames.append(time.monotonic())
            elif message["type"] == "websocket.close":
                other.append(("closed", message))

        scope = {"type": "websocket", "path": "/ws", "raw_path": b"/ws", "query_string": b"", "root_path": "",
                 "headers": [(b"host", b"testserver")], "scheme": "ws", "server": ("testserver", 80),
                 "client": ("127.0.0.1", 41000), "subprotocols": [], "asgi": {"version": "3.0"}}
        await inbox.put({"type": "websocket.connect"})
        session = asyncio.create_task(app(scope, inbox.get, send))
        await asyncio.wait_for(accepted.wait(), 5)
        azimuth = 0
        while time.monotonic() < until:
            azimuth += 1
            update = {"type": "view", "moving": True, "dataset": "cthead", "width": 16, "height": 16,
                      "view": {"azimuth": azimuth, "elevation": 10}}
            await inbox.put({"type": "websocket.receive", "text": json.dumps(update)})
            await asyncio.sleep(0.02)
        await inbox.put({"type": "websocket.disconnect", "code": 1000})
        await asyncio.wait_for(session, 5)

    https = [httpx.AsyncClient(transport=httpx.ASGITransport(app=app, client=("127.0.0.1", 40000 + i)),
                               base_url="http://testserver") for i in range(6)]
    await asyncio.gather(viewer(), *(rest(i, http) for i, http in enumerate(https)))
    for http in https:
        await http.aclose()
    assert other == []
    median_rest = sorted(rest_frames)[len(rest_frames) // 2]
    assert min(rest_frames) > 0 and median_rest > 10, rest_frames
    assert len(ws_frames) >= 0.5 * median_rest, (len(ws_frames), rest_frames)
