# test_upload_concurrency.py (issue 10, memory bounds): converting an NRRD or NIfTI upload holds about twice its
# volume in server memory (up to 2 x max_upload_bytes, 1 GiB at the defaults), and every upload used to be converted
# at once (as many as the thread pool has threads). settings.max_concurrent_uploads bounds how many are checked and
# converted together; the others wait with their bodies spooled on disk.
from __future__ import annotations

import asyncio
import threading
import time

import httpx
import numpy as np
import pytest

import app.api.routes.datasets as datasets_route
from app.api.deps import get_pool
from app.main import create_app
from tests.conftest import test_settings
from tests.server.test_datasets_route import raw_upload, volume


async def busiest(tmp_path, fake_pool, monkeypatch, limit: int, uploads: int = 4) -> int:
    """The most uploads converted at the same moment when `uploads` arrive together."""
    lock, now, most = threading.Lock(), [0], [0]
    real = datasets_route.store_raw

    def slow_store(*args, **kwargs):
        with lock:
            now[0] += 1
            most[0] = max(most[0], now[0])
        try:
            time.sleep(0.3)
            return real(*args, **kwargs)
        finally:
            with lock:
                now[0] -= 1

    monkeypatch.setattr(datasets_route, "store_raw", slow_store)
    app = create_app(test_settings(tmp_path / f"limit{limit}", max_concurrent_uploads=limit))
    app.dependency_overrides[get_pool] = lambda: fake_pool
    small = volume(np.uint8, (8, 8, 8))
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://testserver") as c:
        replies = await asyncio.gather(*[c.post("/datasets", files=raw_upload(small), data={"name": f"u{n}"})
                                         for n in range(uploads)])
    assert [r.status_code for r in replies] == [201] * uploads, [r.text[:200] for r in replies]
    return most[0]


async def test_at_most_max_concurrent_uploads_are_converted_at_once(tmp_path, fake_pool, monkeypatch):
    assert await busiest(tmp_path, fake_pool, monkeypatch, limit=1) == 1
    assert await busiest(tmp_path, fake_pool, monkeypatch, limit=2) == 2  # they do run side by side, up to it
    assert await busiest(tmp_path, fake_pool, monkeypatch, limit=8) == 4


def test_the_default_bounds_conversions():
    from app.core.settings import Settings
    assert Settings.model_fields["max_concurrent_uploads"].default == 2
    with pytest.raises(ValueError):
        Settings(max_concurrent_uploads=0)
