# test_heartbeat_large_reply.py (issue 10, "/health ... heartbeats answered even during a long render"): a large
# reply in transit must not look like a dead pool. The heartbeat used to share the requests' DEALER, so its ping
# replies queued behind the frame on the same connection: a 4096^2 float frame (256 MiB) held them about 2.5 s and
# an 8192^2 one (1 GiB) 8 s on this host, /health said "unresponsive" and the supervisor restarted a healthy pool
# (the client got 503, or its 200 and then a restart). The real service and the real pool.
from __future__ import annotations

import threading
import time

import httpx
import pytest

from tests.e2e.conftest import SWPOOL, start_service, stop_service

pytestmark = pytest.mark.e2e

TIMEOUT_S = 1.0  # heartbeat_timeout_s: a ping unanswered this long is a miss (2 misses: dead)


@pytest.fixture(scope="module")
def quick_heartbeat(tmp_path_factory):
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    svc = start_service(tmp_path_factory.mktemp("heartbeat"), SHEARWATER_HEARTBEAT_INTERVAL_S="0.2",
                        SHEARWATER_HEARTBEAT_TIMEOUT_S=str(TIMEOUT_S), SHEARWATER_HEARTBEAT_MISSES="2",
                        SHEARWATER_RENDER_TIMEOUT_S="60", SHEARWATER_REQUEST_TIMEOUT_S="90")
    yield svc
    stop_service(svc)


def test_a_large_reply_in_transit_is_not_a_dead_pool(quick_heartbeat):
    service = quick_heartbeat
    with service.http(timeout=90) as c:
        assert c.post("/render", json={"dataset": "cthead", "width": 64, "height": 64}).status_code == 200
        generation = service.health()["pool"]["generation"]
        polls: list[tuple[float, int, str]] = []
        done = threading.Event()

        def poll():
            with httpx.Client(timeout=10) as h:
                while not done.is_set():
                    r = h.get(service.url + "health")
                    polls.append((time.monotonic(), r.status_code, r.json()["status"]))
                    time.sleep(0.1)

        poller = threading.Thread(target=poll)
        poller.start()
        t0 = time.monotonic()
        try:
            for _ in range(2):  # 256 MiB each, back to back
                r = c.post("/render", json={"dataset": "cthead", "width": 4096, "height": 4096, "format": "float"})
                assert r.status_code == 200, r.text[:300]
                assert len(r.content) == 4096 * 4096 * 4 * 4
            took = time.monotonic() - t0
            time.sleep(2 * TIMEOUT_S + 0.5)  # a restart the frames caused would be under way by now
        finally:
            done.set()
            poller.join()
    assert took > TIMEOUT_S, f"the frames took {took:.1f} s: too short to show anything"
    bad = [p for p in polls if p[1] != 200]
    assert not bad, f"/health was not ok {len(bad)} times during {took:.1f} s of large replies: {bad[:3]}"
    health = service.health()
    assert health["pool"]["generation"] == generation and health["pool"]["restarts"] == 0, health["pool"]
