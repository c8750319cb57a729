# conftest.py: shared fixtures. Route tests build the app with pool_autostart = False and inject a
# FakePool through app/api/deps.py (the only stand-in for the pool anywhere); e2e tests (tests/e2e/)
# always run the real pool.
from __future__ import annotations

import asyncio
import io
import json
import warnings
from pathlib import Path
from typing import Any

import pytest

warnings.filterwarnings("ignore", message=".*httpx.*", category=DeprecationWarning)

from fastapi.testclient import TestClient  # noqa: E402
from PIL import Image  # noqa: E402

from app.api.deps import get_pool  # noqa: E402
from app.core.settings import Settings  # noqa: E402
from app.main import create_app  # noqa: E402
from app.models import PoolInfo  # noqa: E402
from app.pool_client import PoolBusy, PoolReply, PoolReplyError, PoolUnavailable  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
PROTO = REPO / "proto"


class FakePool:
    """A PoolService for route tests: answers like the protocol says, optionally slow, failing or hung.

    Its images are flat colours that depend on the view, so a test can tell views apart."""

    def __init__(self, ranks: int = 2, delay: float = 0.0):
        self.ranks_ = ranks
        self.delay = delay
        self.state_ = "up"
        self.hang = False
        self.busy = False
        self.error: dict[str, Any] | None = None   # the next render replies ok: false with this
        self.requests: list[dict[str, Any]] = []
        self.render_times: list[float] = []
        self.resident: list[str] = []
        self.restarted_with: list[int | None] = []
        self.heartbeat_age: float | None = 0.1       # seconds since the pool last answered (PoolInfo.last_heartbeat_s)

    @property
    def state(self) -> str:
        return self.state_

    @property
    def ranks(self) -> int | None:
        return self.ranks_ if self.state_ == "up" else None

    def info(self) -> PoolInfo:
        return PoolInfo(state=self.state_, managed=True, endpoint="fake://", ranks=self.ranks,
                        ranks_wanted=self.ranks_, retry_after_s=None if self.state_ == "up" else 3,
                        last_heartbeat_s=self.heartbeat_age)

    def retry_after(self) -> int:
        return 3

    async def restart(self, ranks: int | None = None) -> str:
        self.restarted_with.append(ranks)
        if ranks:
            self.ranks_ = ranks
        return "fakeprogress"

    async def request(self, header, *, timeout_s=None, budget_s=None) -> PoolReply:
        self.requests.append(header)
        if self.state_ != "up":
            raise PoolUnavailable("the pool is restarting", 3)
        if self.busy:
            raise PoolBusy("busy", 1)
        if self.hang:
            await asyncio.sleep(3600)
        if self.delay:
            await asyncio.sleep(self.delay)
        kind = header["type"]
        base = {"v": 1, "ok": True, "id": header.get("id"), "type": kind}
        if kind == "ping":
            return PoolReply({**base, "ranks": self.ranks_}, None, 0.1, 0.0)
        if kind == "status":
            return PoolReply({**base, "ranks": self.ranks_, "datasets": [{"name": n} for n in self.resident],
                              "requests_served": len(self.requests), "uptime_s": 1.0,
                              "memory_limit_bytes": 1 << 30}, None, 0.1, 0.0)
        if kind == "load":
            self.resident.append(header["dataset"])
            return PoolReply({**base, "dataset": header["dataset"], "load_ms": 12.5}, None, 12.6, 0.0)
        if kind == "unload":
            was = header["dataset"] in self.resident
            self.resident = [n for n in self.resident if n != header["dataset"]]
            return PoolReply({**base, "dataset": header["dataset"], "unloaded": was}, None, 0.1, 0.0)
        assert kind == "render", kind
        if self.error is not None:
            error, self.error = self.error, None
            raise PoolReplyError(error, {**base, "ok": False, "error": error})
        self.render_times.append(asyncio.get_running_loop().time())
        w, h, fmt = header["width"], header["height"], header["format"]
        colour = (int(header["view"]["azimuth"]) % 256, int(header["view"]["elevation"]) % 256, 77, 255)
        img = Image.new("RGBA", (w, h), colour)
        buf = io.BytesIO()
        if fmt == "png":
            img.save(buf, "PNG")
            ctype = "image/png"
        elif fmt == "jpeg":
            img.convert("RGB").save(buf, "JPEG", quality=header.get("jpeg_quality", 90))
            ctype = "image/jpeg"
        else:
            buf.write(img.tobytes())
            ctype = "application/octet-stream"
        reply = {**base, "width": w, "height": h, "format": fmt, "content_type": ctype,
                 "partition": {"method": header["method"] if header["method"] != "auto" else "1d", "case": 1,
                               "tan_theta": 0.1, "grid": [self.ranks_, 1], "principal_axis": "z"},
                 "repartitioned": True, "bytes_moved": 1024, "voxels_composited": w * h,
                 "timings_ms": {"repartition": 0.5, "render": 2.0, "warp": 0.3, "composite": 0.4, "encode": 0.2,
                                "total": 3.4},
                 "ranks": [{"rank": r, "render_ms": 2.0, "warp_ms": 0.3, "composite_ms": 0.4, "voxels": 10,
                            "voxels_composited": 5, "bytes_sent": 100} for r in range(self.ranks_)]}
        return PoolReply(reply, buf.getvalue(), 3.6, 0.0)


def test_settings(tmp_path: Path, **overrides) -> Settings:
    values = dict(pool_autostart=False, data_dirs=[DATA], upload_dir=tmp_path / "uploads", ranks=2,
                  pool_cache_dir=tmp_path / "cache",
                  request_timeout_s=5.0, ws_rest_ms=100.0, allowed_hosts=["testserver"])  # TestClient's Host
    values.update(overrides)
    return Settings(**values)


test_settings.__test__ = False  # a helper, not a test


@pytest.fixture
def fake_pool() -> FakePool:
    return FakePool()


@pytest.fixture
def make_client(tmp_path):
    """make_client(pool, **settings) -> a TestClient over an app whose pool is `pool`."""
    clients = []

    def make(pool: Any = None, **overrides) -> TestClient:
        app = create_app(test_settings(tmp_path, **overrides))
        if pool is not None:
            app.dependency_overrides[get_pool] = lambda: pool
        client = TestClient(app)
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for c in clients:
        c.__exit__(None, None, None)


@pytest.fixture
def client(make_client, fake_pool) -> TestClient:
    return make_client(fake_pool)


def load_vectors() -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted((PROTO / "vectors").glob("*.json"))]
