# test_estimate_fields.py: quality.max_rmse reaches the pool, the pool's estimate fields (estimated_rmse, estimate,
# quality_used, quality_choice) reach REST (metadata, Server-Timing `est-rmse`, X-Estimated-RMSE) and WebSocket frames.
from __future__ import annotations

import json

import pytest

from tests.conftest import FakePool
from tests.server.test_render_route import GOOD, with_
from tests.server.test_ws import next_frame, view


class EstimatingPool(FakePool):
    """Answers as a pool with estimates does (engine/error_estimate.h): pending first, then a number."""

    def __init__(self, ready: bool):
        super().__init__()
        self.ready = ready

    async def request(self, header, **kwargs):
        reply = await super().request(header, **kwargs)
        if header["type"] == "render":
            q = header.get("quality", {})
            reply.header["quality_used"] = {"ert": q.get("ert", 1.0), "min_opacity": q.get("min_opacity", 0.0),
                                            "mode": q.get("mode", "still")}
            reply.header["estimated_rmse"] = 2.5 if self.ready else None
            reply.header["estimate"] = "ready" if self.ready else "pending"
            if "max_rmse" in q:
                reply.header["quality_choice"] = "met" if self.ready else "pending"
        return reply


def test_max_rmse_is_forwarded_and_left_out_when_absent(make_client):
    pool = EstimatingPool(ready=True)
    client = make_client(pool)
    assert client.post("/render", json=with_(quality__max_rmse=3.5)).status_code == 200
    assert pool.requests[-1]["quality"]["max_rmse"] == 3.5
    assert client.post("/render", json=GOOD).status_code == 200
    assert "max_rmse" not in pool.requests[-1]["quality"]


@pytest.mark.parametrize("value", [0, -1, 255.5, "small", True])
def test_bad_max_rmse_is_422_naming_the_field(make_client, value):
    pool = EstimatingPool(ready=True)
    r = make_client(pool).post("/render", json=with_(quality__max_rmse=value))
    assert r.status_code == 422, r.text
    assert r.json()["error"]["field"] == "quality.max_rmse"
    assert not pool.requests


def test_estimate_in_server_timing_header_and_metadata(make_client):
    client = make_client(EstimatingPool(ready=True))
    r = client.post("/render", json=with_(quality__max_rmse=3.0))
    assert r.status_code == 200, r.text
    assert 'est-rmse;desc="2.500"' in r.headers["server-timing"]
    assert r.headers["x-estimated-rmse"] == "2.500"
    meta = client.post("/render?metadata=true", json=with_(quality__max_rmse=3.0)).json()["metadata"]
    assert meta["estimated_rmse"] == 2.5 and meta["estimate"] == "ready" and meta["quality_choice"] == "met"
    assert meta["quality_used"] == {"ert": 1.0, "min_opacity": 0.0, "mode": "still"}


def test_pending_estimate_says_so(make_client):
    client = make_client(EstimatingPool(ready=False))
    r = client.post("/render", json=GOOD)
    assert 'est-rmse;desc="pending"' in r.headers["server-timing"]
    assert r.headers["x-estimated-rmse"] == "pending"
    meta = client.post("/render?metadata=true", json=GOOD).json()["metadata"]
    assert meta["estimated_rmse"] is None and meta["estimate"] == "pending"


def test_a_pool_without_estimates_adds_no_entry(client):
    r = client.post("/render", json=GOOD)
    assert "est-rmse" not in r.headers["server-timing"] and "x-estimated-rmse" not in r.headers


def test_websocket_frame_header_carries_the_estimate(make_client):
    client = make_client(EstimatingPool(ready=True))
    with client.websocket_connect("/ws") as ws:
        ws.send_text(view(40, quality={"max_rmse": 4.0}))
        header, _ = next_frame(ws)
        while header["view"]["azimuth"] != 40:
            header, _ = next_frame(ws)
        assert header["estimated_rmse"] == 2.5 and header["estimate"] == "ready"
        assert header["quality_choice"] == "met" and header["quality_used"]["mode"] == "still"
