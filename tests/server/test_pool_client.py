# test_pool_client.py: PoolClient's socket, read from a callback on its ZMQ_FD, against a ROUTER peer standing in for
# rank 0 (the framing of proto/README.md: [empty, header] in, [empty, header, image] out).
from __future__ import annotations

import asyncio
import json
import threading

import pytest
import zmq

from app.pool_client import PoolClient, PoolReplyError, PoolUnavailable, encode_header, header

IMAGE = bytes(range(256)) * 256  # 64 KiB: above pyzmq's copy threshold, so it arrives as a view


class Peer(threading.Thread):
    """Answers every request; `hold` requests are kept and answered together once that many have come."""

    def __init__(self, ctx: zmq.Context, endpoint: str, hold: int = 1):
        super().__init__(daemon=True)
        self.sock = ctx.socket(zmq.ROUTER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.bind(endpoint)
        self.hold = hold
        self.stop = threading.Event()

    def run(self) -> None:
        held = []
        while not self.stop.is_set():
            if not self.sock.poll(20):
                continue
            ident, _, raw = self.sock.recv_multipart()
            request = json.loads(raw)
            held.append((ident, request))
            if len(held) < self.hold:
                continue
            for ident, request in held:
                reply = {"v": 1, "ok": request.get("width") != 13, "id": request["id"], "type": request["type"]}
                if not reply["ok"]:
                    reply["error"] = {"code": "invalid_request", "field": "width", "message": "unlucky"}
                self.sock.send_multipart([ident, b"", json.dumps(reply).encode(), IMAGE])
            held = []
        self.sock.close()


@pytest.fixture
def pool_peer(tmp_path):
    ctx = zmq.Context()
    peers = []

    def make(hold: int = 1) -> str:
        endpoint = f"ipc://{tmp_path}/pool-{len(peers)}.sock"
        peer = Peer(ctx, endpoint, hold)
        peer.start()
        peers.append(peer)
        return endpoint

    yield ctx, make
    for p in peers:
        p.stop.set()
        p.join(2)
    ctx.destroy(linger=0)  # also a client a failed test left open


async def test_replies_are_matched_and_the_image_is_not_copied(pool_peer):
    ctx, make = pool_peer
    client = PoolClient(ctx, make(), generation=1)
    client.open()
    reply = await client.request(header("render", width=64), timeout_s=5, budget_s=5)
    assert reply.header["ok"] is True and reply.header["type"] == "render"
    assert isinstance(reply.payload, memoryview) and bytes(reply.payload) == IMAGE
    assert reply.round_trip_ms > 0 and reply.queue_ms >= 0 and client.outstanding == 0
    with pytest.raises(PoolReplyError) as e:
        await client.request(header("render", width=13), timeout_s=5, budget_s=5)
    assert e.value.error["field"] == "width" and client.outstanding == 0
    client.close(PoolUnavailable("done"))


async def test_many_requests_in_flight_and_replies_that_arrive_together_all_come_back(pool_peer):
    """Replies sent back to back land while the client is sending: none may wait for a descriptor edge that
    already went by (after each send the client looks at ZMQ_EVENTS)."""
    ctx, make = pool_peer
    client = PoolClient(ctx, make(hold=4), generation=1)
    client.open()
    for _ in range(25):
        replies = await asyncio.wait_for(asyncio.gather(
            *(client.request(header("render", width=64 + k), timeout_s=5, budget_s=5) for k in range(8))), 10)
        assert [r.header["ok"] for r in replies] == [True] * 8
    assert client.outstanding == 0 and client.replies == 200
    client.close(PoolUnavailable("done"))


async def test_a_closed_client_stops_reading_and_fails_its_waiters(pool_peer):
    ctx, make = pool_peer
    client = PoolClient(ctx, make(hold=2), generation=1)  # the peer holds the first request: it stays in flight
    client.open()
    waiter = asyncio.create_task(client.request(header("render", width=64), timeout_s=5, budget_s=5))
    await asyncio.sleep(0.05)
    fd = client._fd
    client.close(PoolUnavailable("gone", 4))
    with pytest.raises(PoolUnavailable) as e:
        await waiter
    assert e.value.retry_after == 4 and client._fd is None
    loop = asyncio.get_running_loop()
    assert not loop.remove_reader(fd)  # nothing left watching the closed socket's descriptor
    with pytest.raises(PoolUnavailable):
        await client.request(header("ping"), timeout_s=1, budget_s=1)


def test_encode_header_gives_json_dumps_values_and_refuses_non_finite_numbers():
    h = header("render", id="g1-7", dataset="cthead", view={"azimuth": 33.5, "elevation": -1e-7, "zoom": 1.0},
               width=256, grid=None, background=[0.0, 0.25, 1.0], transfer_function="ct-bone é")
    for named in ("ct-bone é", "named NaN or Infinity"):  # the serializer's text; the words in a string (json.dumps')
        h["transfer_function"] = named
        text = encode_header(h)
        assert isinstance(text, bytes) and json.loads(text) == h == json.loads(json.dumps(h, allow_nan=False))
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError):
            encode_header(header("render", id="x", view={"azimuth": bad}))
