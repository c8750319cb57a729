# test_pool_client_ring.py: PoolClient's side of the reply ring (mpi_backend/src/pool/reply_ring.h), against a
# ROUTER peer standing in for rank 0 with a ring of its own (a memfd of the same layout, offered in ping replies).
from __future__ import annotations

import asyncio
import json
import mmap
import os
import struct
import threading

import pytest
import zmq

from app.pool_client import PoolClient, PoolReplyError, PoolUnavailable, ReplyRingLayout as L, header

IMAGE = bytes(range(256)) * 256  # 64 KiB
SLOTS, SLOT_BYTES = 2, 128 * 1024
HEADER_BYTES = 4096


class RingPeer(threading.Thread):
    """Rank 0 with a reply ring: pings get the offer; a render's image goes into the lowest free slot when the
    client is attached and it fits (`image_bytes` sets its size), else as frame 2. `corrupt` makes the next ring
    reply name a seq the slot does not hold (a slot reused under the client)."""

    def __init__(self, ctx: zmq.Context, endpoint: str, nonce: int = 0x1234_5678_9abc_def0):
        super().__init__(daemon=True)
        self.sock = ctx.socket(zmq.ROUTER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.bind(endpoint)
        self.stop = threading.Event()
        self.fd = os.memfd_create("test-ring")
        self.size = HEADER_BYTES + SLOTS * SLOT_BYTES
        os.ftruncate(self.fd, self.size)
        self.mm = mmap.mmap(self.fd, self.size)
        self.mm[0:8] = L.MAGIC
        struct.pack_into("<QIIQQ", self.mm, 8, nonce, SLOTS, 4, SLOT_BYTES, HEADER_BYTES)
        self.offer = {"path": f"/proc/{os.getpid()}/fd/{self.fd}", "bytes": self.size, "nonce": f"{nonce:016x}"}
        self.seq = 0
        self.image_bytes = len(IMAGE)
        self.corrupt = False
        self.frames_sent = []  # frame count of each render reply

    def word(self, at: int) -> int:
        return struct.unpack_from("<Q", self.mm, at)[0]

    def attached(self, ident: bytes) -> bool:
        for e in range(4):
            at = L.ENTRY_TABLE + e * L.ENTRY_BYTES
            n = struct.unpack_from("<I", self.mm, at)[0]
            if n == len(ident) and self.mm[at + 8:at + 8 + n] == ident:
                return True
        return False

    def written(self, k: int) -> int:
        return self.word(L.SLOT_TABLE + k * L.SLOT_WORD_BYTES)

    def released(self, k: int) -> int:
        return self.word(L.SLOT_TABLE + k * L.SLOT_WORD_BYTES + 32)

    def place(self, ident: bytes, image: bytes) -> dict | None:
        if not self.attached(ident) or len(image) > SLOT_BYTES:
            return None
        for k in range(SLOTS):
            if self.written(k) == self.released(k):
                self.seq += 1
                at, offset = L.SLOT_TABLE + k * L.SLOT_WORD_BYTES, HEADER_BYTES + k * SLOT_BYTES
                struct.pack_into("<Q", self.mm, at, 0)
                self.mm[offset:offset + len(image)] = image
                struct.pack_into("<Q", self.mm, at, self.seq)
                seq = self.seq + 1000 if self.corrupt else self.seq
                self.corrupt = False
                return {"slot": k, "offset": offset, "length": len(image), "seq": seq}
        return None

    def run(self) -> None:
        while not self.stop.is_set():
            if not self.sock.poll(20):
                continue
            ident, _, raw = self.sock.recv_multipart()
            request = json.loads(raw)
            reply = {"v": 1, "ok": True, "id": request["id"], "type": request["type"]}
            if request["type"] == "ping":
                self.sock.send_multipart([ident, b"", json.dumps({**reply, "reply_ring": self.offer}).encode()])
                continue
            image = (IMAGE * 4)[:self.image_bytes]
            ref = self.place(ident, image)
            frames = [json.dumps({**reply, "ring": ref}).encode()] if ref else [json.dumps(reply).encode(), image]
            self.frames_sent.append(len(frames))
            self.sock.send_multipart([ident, b"", *frames])
        self.sock.close()


@pytest.fixture
def ring_peer(tmp_path):
    ctx = zmq.Context()
    peers = []

    def make(**kw) -> RingPeer:
        peer = RingPeer(ctx, f"ipc://{tmp_path}/ring-{len(peers)}.sock", **kw)
        peer.start()
        peers.append(peer)
        return peer

    yield ctx, make
    for p in peers:
        p.stop.set()
        p.join(2)
    ctx.destroy(linger=0)


def endpoint(peer: RingPeer) -> str:
    return peer.sock.getsockopt_string(zmq.LAST_ENDPOINT)


async def pinged_client(ctx: zmq.Context, peer: RingPeer, **kw) -> PoolClient:
    """A client that has had one ping reply (with the ring's offer, when the peer makes one)."""
    client = PoolClient(ctx, endpoint(peer), generation=kw.pop("generation", 1), **kw)
    client.open()
    await client.request(header("ping"), timeout_s=5, budget_s=5)
    return client


async def render(client: PoolClient):
    return await client.request(header("render", width=64), timeout_s=5, budget_s=5)


async def test_after_a_ping_the_image_comes_through_the_ring_and_its_slot_is_released(ring_peer):
    ctx, make = ring_peer
    peer = make()
    client = PoolClient(ctx, endpoint(peer), generation=1)
    client.open()
    first = await render(client)  # not attached yet: the bytes as frame 2
    assert bytes(first.payload) == IMAGE and peer.frames_sent == [2] and client.ring is None
    ping = await client.request(header("ping"), timeout_s=5, budget_s=5)
    assert client.ring is not None and "reply_ring" not in ping.header
    for n in range(3):
        reply = await render(client)
        assert isinstance(reply.payload, memoryview) and reply.payload == IMAGE and "ring" not in reply.header
        assert peer.written(0) == peer.seq and peer.released(0) != peer.seq  # the view is the slot: held
        del reply  # the response sent: its last view goes, and the slot with it (once the loop's
        await asyncio.sleep(0)  # handle that woke this task, holding the reply's future, is done)
        assert peer.released(0) == peer.written(0) == peer.seq
    assert peer.frames_sent == [2, 1, 1, 1] and client.ring_replies == 3
    kept = [await render(client) for _ in range(2)]  # payloads still held: the next reply takes the next slot
    assert [peer.written(k) for k in range(SLOTS)] == [peer.seq - 1, peer.seq] and client.ring.held == 2
    third = await render(client)  # every slot held: the bytes come over ZeroMQ, nothing waits
    assert peer.frames_sent[-1] == 2 and bytes(third.payload) == IMAGE
    assert [bytes(r.payload) for r in kept] == [IMAGE, IMAGE]  # never overwritten while held
    client.close(PoolUnavailable("done"))
    assert peer.attached(client.routing_id)  # closed with views alive: still attached (their slots stay held)
    kept.clear()
    await asyncio.sleep(0)
    assert not peer.attached(client.routing_id)  # the last view gone: detached and unmapped


async def test_ring_views_of_different_lengths_share_a_few_block_types_and_hold_their_slot(ring_peer):
    ctx, make = ring_peer
    peer = make()
    client = await pinged_client(ctx, peer)
    kinds = set()
    try:
        for n in (65536, 65535, 1000, 1, 40001):  # every encoded frame has a length of its own
            peer.image_bytes = n
            reply = await render(client)
            payload = reply.payload
            del reply
            assert isinstance(payload, memoryview) and len(payload) == n and payload.nbytes == n
            assert payload == (IMAGE * 4)[:n]
            kinds.add(type(payload.obj))  # the ctypes block the view holds
            held = payload[10:20]  # a view of the view still holds the slot
            del payload
            await asyncio.sleep(0)
            assert peer.released(0) != peer.written(0) == peer.seq
            del held
            await asyncio.sleep(0)
            assert peer.released(0) == peer.written(0) == peer.seq
        assert len(kinds) == 1  # one type (64 KiB) for all five lengths, not a type per length
    finally:
        client.close(PoolUnavailable("done"))


async def test_an_image_larger_than_a_slot_comes_as_bytes(ring_peer):
    ctx, make = ring_peer
    peer = make()
    client = await pinged_client(ctx, peer)
    peer.image_bytes = SLOT_BYTES + 1
    big = await render(client)
    assert len(big.payload) == SLOT_BYTES + 1 and bytes(big.payload[:len(IMAGE)]) == IMAGE
    assert peer.frames_sent == [2] and client.ring_replies == 0
    client.close(PoolUnavailable("done"))


async def test_a_ring_of_another_host_is_not_attached(ring_peer, tmp_path):
    """A wrong nonce (the path names some other memory) or a path that does not exist: the bytes, as before."""
    ctx, make = ring_peer
    for spoil in ({"nonce": "00000000000000ff"}, {"path": str(tmp_path / "none")}, {"bytes": 4096}):
        peer = make()
        peer.offer = {**peer.offer, **spoil}
        client = await pinged_client(ctx, peer)
        assert client.ring is None, spoil
        assert bytes((await render(client)).payload) == IMAGE and peer.frames_sent == [2]
        client.close(PoolUnavailable("done"))


async def test_a_slot_reused_under_the_client_is_an_error_never_torn_bytes(ring_peer):
    ctx, make = ring_peer
    peer = make()
    client = await pinged_client(ctx, peer)
    peer.corrupt = True
    with pytest.raises(PoolReplyError) as e:
        await render(client)
    assert e.value.error["code"] == "internal"
    assert (await render(client)).payload == IMAGE  # and it keeps serving
    client.close(PoolUnavailable("done"))


async def test_a_closed_client_detaches_and_one_that_opts_out_never_attaches(ring_peer):
    ctx, make = ring_peer
    peer = make()
    client = await pinged_client(ctx, peer)
    assert peer.attached(client.routing_id)
    client.close(PoolUnavailable("done"))
    assert not peer.attached(client.routing_id) and client.ring is None
    plain = await pinged_client(ctx, peer, generation=2, reply_ring=False)
    assert plain.ring is None and not peer.attached(plain.routing_id)
    assert bytes((await render(plain)).payload) == IMAGE
    plain.close(PoolUnavailable("done"))


async def test_a_full_attach_table_is_not_attached_and_no_other_client_is_detached(ring_peer):
    """Taking a live client's entry would let rank 0 reuse slots whose views are still being sent."""
    ctx, make = ring_peer
    peer = make()
    clients = [await pinged_client(ctx, peer) for _ in range(5)]
    assert [c.ring is not None for c in clients] == [True, True, True, True, False]
    assert all(peer.attached(c.routing_id) for c in clients[:4]) and not peer.attached(clients[4].routing_id)
    held = await render(clients[0])  # the first client's view stays valid and its slot held
    assert bytes((await render(clients[4])).payload) == IMAGE and peer.frames_sent[-1] == 2
    assert held.payload == IMAGE
    for c in clients:
        c.close(PoolUnavailable("done"))
