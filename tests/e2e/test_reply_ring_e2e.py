# test_reply_ring_e2e.py: the reply ring with a real swpool (mpi_backend/src/pool/reply_ring.h): after a ping a
# client gets its images through the ring, the same bytes as a client that takes them over ZeroMQ; a reply larger
# than a slot comes over ZeroMQ; the pool leaves no file behind in /dev/shm.
from __future__ import annotations

import asyncio
import os
import subprocess
from pathlib import Path

import pytest
import zmq

from app.pool_client import PoolClient, PoolUnavailable, header
from tests.conftest import DATA
from tests.e2e.conftest import SWPOOL


def start_pool(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    endpoint = f"ipc://{tmp_path}/ring-pool.sock"
    env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
    proc = subprocess.Popen(["mpirun", "-np", "2", "--oversubscribe", "--mca", "pml", "ob1", "--mca", "btl", "self,vader",
                             str(SWPOOL), "--endpoint", endpoint, "--data-dir", str(DATA), "--estimate", "false", *extra],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    return proc, endpoint


async def connect(ctx: zmq.Context, endpoint: str, generation: int, ring: bool = True) -> PoolClient:
    client = PoolClient(ctx, endpoint, generation, reply_ring=ring)
    client.open()
    for _ in range(300):
        try:
            await client.request(header("ping"), timeout_s=0.2, budget_s=5)
            return client
        except Exception:
            await asyncio.sleep(0.1)
    raise AssertionError("the pool did not answer a ping")


def render_header(azimuth: float, size: int) -> dict:
    return header("render", dataset="cthead", width=size, height=size, transfer_function="ct-bone", format="raw",
                  view={"azimuth": azimuth, "elevation": 15, "roll": 0, "zoom": 1})


async def images(client: PoolClient, size: int) -> list[bytes]:
    out = []
    for azimuth in (0, 35, 80):
        reply = await client.request(render_header(azimuth, size), timeout_s=30, budget_s=30)
        out.append(bytes(reply.payload))
    return out


async def run_pool(tmp_path: Path, slot_mb: str, size: int) -> tuple[list[bytes], list[bytes], int, int]:
    shm_before = set(os.listdir("/dev/shm"))
    proc, endpoint = start_pool(tmp_path, "--reply-slot-mb", slot_mb)
    ctx = zmq.Context()
    try:
        ringed = await connect(ctx, endpoint, 1)
        plain = await connect(ctx, endpoint, 2, ring=False)
        assert ringed.ring is not None and plain.ring is None
        a, b = await images(ringed, size), await images(plain, size)
        through_ring, plain_ring = ringed.ring_replies, plain.ring_replies
        ringed.close(PoolUnavailable("done"))
        await plain.request(header("shutdown"), timeout_s=10, budget_s=10)
        plain.close(PoolUnavailable("done"))
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
        ctx.destroy(linger=0)
    assert set(os.listdir("/dev/shm")) - shm_before == set()  # the ring is a memfd: no file to leak
    return a, b, through_ring, plain_ring


async def test_images_through_the_ring_equal_the_bytes_over_zeromq(tmp_path):
    ringed, plain, through_ring, plain_ring = await run_pool(tmp_path, "4", 256)
    assert through_ring == 3 and plain_ring == 0
    assert all(len(x) == 256 * 256 * 4 for x in ringed) and ringed == plain
    assert len(set(ringed)) == 3  # three views, three images: no slot served a stale frame


async def test_a_reply_larger_than_a_slot_comes_over_zeromq(tmp_path):
    ringed, plain, through_ring, _ = await run_pool(tmp_path, "0.0625", 256)  # 64 KiB slots, 256 KiB images
    assert through_ring == 0 and ringed == plain and len(ringed[0]) == 256 * 256 * 4
