# test_render_budget.py (issue 10, reliability): how long the supervisor lets the pool serve a request before it
# counts as stuck and restarts it. A flat render_timeout_s (30 s) killed a healthy pool under every client when the
# first render of a large upload built its per-rank modules (a 254 KiB gzip upload of 512x512x1024: 57 s load, then
# 19 s of repartition, past 30 s on a busy host; results/reliability.md, probe 3c). The budget of a request naming a
# data set is render_timeout_s plus the longest that data set took in this pool; load_timeout_s more while unknown.
from __future__ import annotations

from app.core.metrics import Metrics
from app.pool_client import PoolReply
from app.progress import ProgressTracker
from app.supervisor import Supervisor
from tests.server.test_supervisor import settings


class RecordingClient:
    """Stands in for the PoolClient: answers at once, as if the pool had served each request for `served_s`."""

    outstanding = 0

    def __init__(self):
        self.budgets: list[tuple[str, str | None, float]] = []
        self.served_s = 0.0

    async def request(self, header, timeout_s, budget_s):
        self.budgets.append((header["type"], header.get("dataset"), budget_s))
        return PoolReply(header={"ok": True}, payload=None, round_trip_ms=self.served_s * 1000 + 250.0,
                         queue_ms=250.0)


async def test_a_request_naming_a_data_set_gets_the_time_that_data_set_takes(tmp_path):
    s = settings(tmp_path, render_timeout_s=30.0, load_timeout_s=120.0)
    sup = Supervisor(s, Metrics(), ProgressTracker())
    client = RecordingClient()
    sup._client, sup._state = client, "up"

    async def budget_of(kind, dataset=None, served_s=0.0):
        client.served_s = served_s
        await sup.request({"type": kind, **({"dataset": dataset} if dataset else {})})
        return client.budgets[-1][2]

    assert await budget_of("status") == 30.0                       # nothing to load: the flat budget
    assert await budget_of("render", "fresh", served_s=20.0) == 150.0  # unknown here: it may load it itself
    assert await budget_of("render", "fresh") == 50.0              # it took 20 s once: 30 + 20
    assert await budget_of("load", "big", served_s=57.0) == 120.0  # a load: load_timeout_s
    assert await budget_of("render", "big", served_s=19.0) == 87.0  # 30 + the 57 s its load took
    assert await budget_of("render", "big") == 87.0                # the longest is kept, not the last
    client.served_s = 500.0
    await sup.request({"type": "load", "dataset": "huge"})
    assert await budget_of("render", "huge") == 150.0              # capped at load_timeout_s more
    assert sup.budget({"type": "render", "dataset": "big"}) == 87.0
    sup._served_s.clear()                                          # what _start_once does for a new pool
    assert sup.budget({"type": "render", "dataset": "big"}) == 150.0
    sup._context.term()


async def test_an_explicit_budget_is_kept(tmp_path):
    sup = Supervisor(settings(tmp_path), Metrics(), ProgressTracker())
    client = RecordingClient()
    sup._client, sup._state = client, "up"
    await sup.request({"type": "status"}, budget_s=5.0)
    await sup.request({"type": "load", "dataset": "x"}, budget_s=7.0)
    assert [b for _, _, b in client.budgets] == [5.0, 7.0]
    sup._context.term()
