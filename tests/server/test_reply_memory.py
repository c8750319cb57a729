# test_reply_memory.py: the server's memory for replies in flight is reserved before the pool renders and
# released once the response is sent: 413 for a reply that alone exceeds settings.max_reply_memory_bytes,
# 503 + Retry-After while others hold what is left, nothing held after a reply (REST, metadata, WebSocket).
from __future__ import annotations

import asyncio

import httpx
import pytest

from app.api.deps import get_pool
from app.core.reply_memory import ReplyMemory, reply_bytes
from app.errors import ApiError
from app.main import create_app
from tests.conftest import FakePool, test_settings
from tests.server.test_ws import next_frame, view

RAW = {"dataset": "cthead", "width": 64, "height": 48, "transfer_function": "ct-bone", "method": "1d",
       "format": "raw"}
ONE = reply_bytes(64, 48, "raw")  # what one such reply reserves


def test_a_reply_reserves_at_least_its_pixels_and_metadata_adds_its_base64_copy():
    assert reply_bytes(64, 48, "raw") >= 64 * 48 * 4
    assert reply_bytes(64, 48, "float") >= 64 * 48 * 16
    assert reply_bytes(64, 48, "raw", metadata=True) >= 64 * 48 * 4 * (1 + 4 / 3)


def test_reserve_refuses_413_alone_and_503_while_others_hold_it():
    m = ReplyMemory(1000, retry_after_s=2)
    with pytest.raises(ApiError) as e:
        m.reserve(1001)
    assert e.value.status_code == 413 and "max_reply_memory_bytes" in e.value.detail
    a = m.reserve(600)
    with pytest.raises(ApiError) as e:
        m.reserve(600)
    assert e.value.status_code == 503 and e.value.headers["Retry-After"] == "2"
    a.release()
    a.release()  # twice gives back once
    assert m.held == 0
    m.reserve(1000).release()


def test_a_reply_over_the_limit_is_413_naming_it_and_the_pool_never_sees_it(make_client, fake_pool):
    client = make_client(fake_pool, max_reply_memory_bytes=ONE - 1)
    before = len(fake_pool.requests)
    r = client.post("/render", json=RAW)
    assert r.status_code == 413, r.text
    assert r.json()["error"]["code"] == "too_large" and "max_reply_memory_bytes" in r.json()["error"]["message"]
    assert len(fake_pool.requests) == before


def test_after_each_reply_nothing_is_held(make_client, fake_pool):
    client = make_client(fake_pool, max_reply_memory_bytes=reply_bytes(64, 48, "raw", metadata=True))
    memory = client.app.state.services.reply_memory
    for path in ("/render", "/render?metadata=true", "/render"):
        r = client.post(path, json=RAW)
        assert r.status_code == 200, r.text
        assert memory.held == 0
    r = client.post("/render", json={**RAW, "dataset": "no-such-data-set"})  # refused before any reservation
    assert r.status_code == 404 and memory.held == 0


def test_a_websocket_frame_releases_its_reply(make_client, fake_pool):
    """Frames of a stream that fits one reply at a time: each is sent, and each gives its memory back."""
    client = make_client(fake_pool, max_reply_memory_bytes=reply_bytes(64, 64, "png"))
    memory = client.app.state.services.reply_memory
    with client.websocket_connect("/ws") as ws:
        for azimuth in (10, 20, 30):
            ws.send_text(view(azimuth))
            errors: list = []
            header, image = next_frame(ws, errors)
            while header["view"]["azimuth"] != azimuth:
                header, image = next_frame(ws, errors)
            assert [e for e in errors if e.get("type") == "error"] == [] and len(image) > 0
            assert memory.held == 0


async def test_concurrent_replies_beyond_the_limit_get_503_with_retry_after(tmp_path):
    """Two renders that fit only one at a time: the second, sent while the first waits for the
    pool, is refused 503 with Retry-After; once the first is answered, a third fits again."""
    pool = FakePool(delay=0.3)
    app = create_app(test_settings(tmp_path, max_reply_memory_bytes=ONE))
    app.dependency_overrides[get_pool] = lambda: pool
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://testserver") as c:
        first = asyncio.create_task(c.post("/render", json=RAW))
        await asyncio.sleep(0.1)
        second = await c.post("/render", json=RAW)
        assert second.status_code == 503 and "Retry-After" in second.headers
        assert "max_reply_memory_bytes" in second.json()["error"]["message"]
        assert (await first).status_code == 200
        assert (await c.post("/render", json=RAW)).status_code == 200
    assert app.state.services.reply_memory.held == 0
