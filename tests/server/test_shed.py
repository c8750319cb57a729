# test_shed.py: a full render queue answers POST /render 503 + Retry-After before the body is parsed,
# held settings.busy_answer_delay_s; other routes and a pool with room are untouched.
from __future__ import annotations

import time

import pytest

RENDER = {"dataset": "cthead", "width": 32, "height": 32}


class FullQueue:
    """Stands in for the supervisor's queue check."""

    def __init__(self) -> None:
        self.full = True

    def queue_full(self, extra: int = 0) -> str | None:
        return "32 requests are already waiting for the pool (limit 32)" if self.full else None


@pytest.fixture
def full(make_client, fake_pool):
    def make(**settings):
        client = make_client(fake_pool, **settings)
        queue = FullQueue()
        client.app.state.services.pool = queue
        return client, queue
    return make


def test_a_full_queue_refuses_renders_cheaply_and_holds_the_answer(full, fake_pool):
    client, queue = full(busy_answer_delay_s=0.2)
    t0 = time.monotonic()
    r = client.post("/render", content=b"not even json")  # refused before the body is looked at
    held = time.monotonic() - t0
    assert r.status_code == 503 and r.headers["retry-after"] == "1"
    assert r.json()["error"]["code"] == "unavailable"
    assert "limit 32" in r.json()["error"]["message"]
    assert held >= 0.2
    assert fake_pool.render_times == []  # the pool never saw it
    queue.full = False
    assert client.post("/render", json=RENDER).status_code == 200


def test_no_delay_and_other_routes_pass(full):
    client, _ = full(busy_answer_delay_s=0)
    t0 = time.monotonic()
    assert client.post("/render", json=RENDER).status_code == 503
    assert time.monotonic() - t0 < 0.2
    assert client.get("/presets").status_code == 200  # only renders are shed


def test_the_guard_answers_a_foreign_page_first(full):
    client, _ = full()
    r = client.post("/render", json=RENDER, headers={"Origin": "https://evil.example"})
    assert r.status_code == 403
