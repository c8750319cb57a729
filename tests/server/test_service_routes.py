# test_service_routes.py: /health, /metrics, /presets, /progress, POST /pool, /docs, the viewer's static files.
from __future__ import annotations

import re

from app.names import METHODS
from tests.conftest import REPO


def test_health_up(client, fake_pool):
    fake_pool.resident = ["cthead"]
    client.get("/datasets")  # refreshes the status reply that /health shows (it sends none itself)
    r = client.get("/health")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["pool"]["state"] == "up" and body["pool"]["ranks"] == 2
    assert body["datasets"] == [{"name": "cthead"}] and body["memory_limit_bytes"] == 1 << 30


def test_health_while_restarting_is_503_with_retry_after(client, fake_pool):
    fake_pool.state_ = "restarting"
    r = client.get("/health")
    assert r.status_code == 503 and r.headers["retry-after"] == "3"
    assert r.json()["status"] == "starting"


def test_metrics_after_renders_and_errors(client):
    client.post("/render", json={"dataset": "cthead", "width": 16, "height": 16})
    client.post("/render", json={"dataset": "cthead", "width": -1})
    text = client.get("/metrics").text
    assert 'shearwater_render_stage_duration_seconds_bucket{le="0.005",stage="render"}' in text
    for stage in ("repartition", "render", "warp", "composite", "encode", "total", "queue", "round_trip"):
        assert f'stage="{stage}"' in text
    assert re.search(r'shearwater_http_requests_total\{method="POST",route="/render",status="200"\} 1\.0', text)
    assert re.search(r'shearwater_http_requests_total\{method="POST",route="/render",status="422"\} 1\.0', text)
    assert 'shearwater_http_request_duration_seconds_bucket{le="0.001",route="/render"}' in text
    assert "shearwater_repartitions_total 1.0" in text
    assert "shearwater_pool_queue_depth" in text
    assert 'shearwater_errors_total{code="invalid_request"}' in text
    assert 'shearwater_renders_total{quality="still",source="http"} 1.0' in text


def test_presets_match_the_renderer(client):
    """The server's preset list is the C++ table in transfer_function.cpp, name for name."""
    source = (REPO / "mpi_backend/src/transfer/transfer_function.cpp").read_text()
    table = source[source.index("preset_names()") - 2000:source.index("preset_names()")]
    cpp = set(re.findall(r'\{"([a-z0-9-]+)", [a-z_0-9]+\}', table))
    body = client.get("/presets").json()
    assert {p["name"] for p in body["presets"]} == cpp
    assert body["methods"] == list(METHODS)


def test_restart_pool_with_new_ranks(client, fake_pool):
    r = client.post("/pool", json={"ranks": 3})
    assert r.status_code == 202 and r.json()["ranks"] == 3
    assert fake_pool.restarted_with == [3]
    r = client.post("/pool", json={"ranks": 0})
    assert r.status_code == 422 and r.json()["error"]["field"] == "ranks"
    r = client.post("/pool", json={"ranks": 999})
    assert r.status_code == 422 and r.json()["error"]["field"] == "ranks"


def test_openapi_docs(client):
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    for path in ("/render", "/datasets", "/presets", "/health", "/metrics", "/progress", "/pool"):
        assert path in spec["paths"], path
    render = spec["components"]["schemas"]["RenderRequest"]["properties"]
    assert render["width"]["maximum"] == 8192 and "transfer_function" in render


def test_viewer_is_served(client):
    r = client.get("/")
    assert r.status_code == 200 and "viewer.js" in r.text
    assert client.get("/viewer.js").status_code == 200
    assert client.get("/results.html").status_code == 200
    assert client.get("/results/../server/app/main.py").status_code == 404


def test_health_does_not_wait_behind_the_render_queue(client, fake_pool):
    """Every pool request hangs (a queue of long renders): /health answers at once from the supervisor's state."""
    import time

    fake_pool.hang = True
    sent = len(fake_pool.requests)
    t0 = time.monotonic()
    r = client.get("/health")
    assert time.monotonic() - t0 < 0.5 and r.status_code == 200 and r.json()["status"] == "ok"
    assert len(fake_pool.requests) <= sent + 1  # at most one background status request, not awaited
    fake_pool.hang = False
    services = client.app.state.services
    if services.loader._refresh is not None:
        client.portal.call(lambda: _cancel(services.loader._refresh))


async def _cancel(task):
    task.cancel()


def test_health_not_ok_without_a_heartbeat_within_the_timeout(make_client, fake_pool):
    client = make_client(fake_pool, heartbeat_timeout_s=3.0)
    fake_pool.heartbeat_age = 2.5
    assert client.get("/health").status_code == 200
    fake_pool.heartbeat_age = 3.5  # SIGSTOPped ranks: pings go unanswered
    r = client.get("/health")
    assert r.status_code == 503 and r.headers["retry-after"] == "3"
    body = r.json()
    assert body["status"] == "unresponsive" and "heartbeat_timeout_s" in body["pool"]["last_error"]
