# test_fuzz_service.py: a short schemathesis run against the real service (the server, its supervisor and a
# 2-rank pool): every route of /openapi.json but POST /pool (a restart per example would be the whole run), a
# few examples each: no 5xx, responses as documented. tests/server/test_fuzz_api.py is the long run (FakePool).
from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from app.request_schema import bounds
from tests.server.test_fuzz_api import CHECKS

pytestmark = pytest.mark.e2e

EXAMPLES = 6  # per route


def test_the_real_service_answers_within_its_schema(service):
    schema = schemathesis.openapi.from_url(service.url + "openapi.json").exclude(path="/pool")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 10
    statuses: list[int] = []
    for operation in operations:
        @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(case=operation.as_strategy())
        def check(case):
            statuses.append(case.call_and_validate(base_url=service.url.rstrip("/"), checks=CHECKS, timeout=30).status_code)

        check()
    assert len(statuses) >= len(operations) and max(statuses) < 500
    assert any(200 <= s < 300 for s in statuses) and any(400 <= s < 500 for s in statuses)
    assert service.health()["status"] == "ok"  # and the service is still up and its pool answering


def test_zoom_1e_170_is_a_422_through_the_whole_service(service):
    """Issue 10 item 10: it was a 500 carrying the C++ exception text."""
    with service.http() as c:
        r = c.post("/render", json={"dataset": "cthead", "width": 32, "height": 32, "view": {"zoom": 1e-170}})
        assert r.status_code == 422, r.text
        zoom = bounds("view.zoom")
        assert r.json()["error"]["field"] == "view.zoom"
        assert f"[{zoom['ge']:g}, {zoom['le']:g}]" in r.json()["error"]["message"]
        assert c.post("/render", json={"dataset": "cthead", "width": 32, "height": 32, "view": {"zoom": zoom["ge"]}}
                      ).status_code == 200
