# test_render_fast_path.py: POST /render's lean path (RenderFastPath) answers the common request itself and
# answers it as the FastAPI route does; everything else, every bad body among it, goes to the route unchanged.
from __future__ import annotations

import json

import pytest
from fastapi import Request

from app.api.deps import get_pool
from app.api.routes.render import RenderFastPath

GOOD = {"dataset": "cthead", "view": {"azimuth": 30, "elevation": 20}, "width": 64, "height": 48,
        "transfer_function": "ct-bone", "method": "1d", "format": "png"}
ROUTE = "/render?metadata=false"  # a query string: the lean path hands it to the FastAPI route


def fast_path(client) -> RenderFastPath:
    node = client.app.middleware_stack
    while node is not None and not isinstance(node, RenderFastPath):
        node = getattr(node, "app", None)
    assert node is not None, "RenderFastPath is not in the middleware stack"
    return node


def comparable(r) -> tuple:
    """Status, body and headers, the Server-Timing durations (they differ run to run) left out."""
    headers = {k: v for k, v in r.headers.items() if k != "server-timing"}
    timing = [part.split(";")[0] for part in r.headers.get("server-timing", "").split(", ")]
    return r.status_code, r.content, headers, timing


def post(client, path, body, **kw):
    if isinstance(body, (bytes, str)):
        return client.post(path, content=body, headers=kw.pop("headers", {"content-type": "application/json"}), **kw)
    return client.post(path, json=body, **kw)


def test_the_common_request_is_served_by_the_lean_path_as_the_route_serves_it(client):
    r = post(client, "/render", GOOD)
    fp = fast_path(client)
    assert r.status_code == 200 and fp.served == 1
    routed = post(client, ROUTE, GOOD)
    assert fp.served == 1  # the route's answer
    assert comparable(r) == comparable(routed)
    assert r.headers["content-type"] == "image/png" and r.headers["x-image-width"] == "64"
    assert {"render", "queue", "pool", "server"} <= set(comparable(r)[3])


def test_accept_json_answers_the_metadata_body_on_both_paths(client):
    r = post(client, "/render", GOOD, headers={"accept": "application/json"})
    assert fast_path(client).served == 1
    routed = post(client, ROUTE, GOOD, headers={"accept": "application/json"})
    assert r.status_code == routed.status_code == 200
    assert r.headers["content-type"] == routed.headers["content-type"] == "application/json"
    a, b = r.json(), routed.json()
    assert a["image_base64"] == b["image_base64"] and a["metadata"].keys() == b["metadata"].keys()


BAD = [
    with_width := {**GOOD, "width": 100000},
    {**GOOD, "view": {"azimuth": "30"}},
    {**GOOD, "colour": 1},
    {**GOOD, "format": "gif"},
    {**GOOD, "quality": {"ert": 2}},
    {k: v for k, v in GOOD.items() if k != "dataset"},
    b'{"dataset": "cthead", "width": NaN}',
    b'{"dataset": "cthead",',
    b"",
    b"[]",
    b'"cthead"',
]


@pytest.mark.parametrize("body", BAD, ids=range(len(BAD)))
def test_a_bad_body_gets_the_routes_own_error(client, body):
    r = post(client, "/render", body)
    assert fast_path(client).served == 0
    routed = post(client, ROUTE, body)
    assert r.status_code in (400, 422) and comparable(r) == comparable(routed)
    assert r.json()["error"]["message"]


def test_a_width_over_the_limit_still_names_the_field_and_the_limit(client):
    r = post(client, "/render", with_width)
    assert r.status_code == 422
    assert r.json()["error"] == {"code": "invalid_request", "field": "width",
                                 "message": "width must be in [1, 8192] (got 100000)"}


@pytest.mark.parametrize("content_type", ["text/plain", "application/x-www-form-urlencoded", None])
def test_other_content_types_go_to_the_route(client, content_type):
    headers = {"content-type": content_type} if content_type else {}
    r = client.post("/render", content=json.dumps(GOOD), headers=headers)
    assert fast_path(client).served == 0
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_request"


def test_errors_from_the_render_are_answered_and_counted_as_the_handler_does(client, fake_pool):
    cases = [({**GOOD, "dataset": "nosuch"}, 404), ({**GOOD, "grid": [3, 1], "method": "2d"}, 422),
             ({**GOOD, "transfer_function": "no-such-preset"}, 404)]
    for body, status in cases:
        r = post(client, "/render", body)
        routed = post(client, ROUTE, body)
        assert r.status_code == status and comparable(r) == comparable(routed)
    fake_pool.busy = True
    r = post(client, "/render", GOOD)
    assert r.status_code == 503 and r.headers["retry-after"] == "1"
    assert fast_path(client).served == 4
    text = client.get("/metrics").text
    assert 'shearwater_errors_total{code="not_found"} 4.0' in text
    assert 'shearwater_http_requests_total{method="POST",route="/render",status="404"} 4.0' in text


def test_a_dependency_override_with_parameters_is_left_to_fastapi(make_client, fake_pool):
    seen = []

    def pool_for(request: Request):
        seen.append(request.url.path)
        return fake_pool

    client = make_client()
    client.app.dependency_overrides[get_pool] = pool_for
    r = post(client, "/render", GOOD)
    assert r.status_code == 200 and seen == ["/render"] and fast_path(client).served == 0


# The lean path is the outermost layer and makes the checks of the layers behind it itself: what they would refuse
# it hands to them (served stays 0), and they answer as before; what they pass it serves, counted as they count.
def test_requests_the_layers_would_refuse_are_theirs_to_answer(make_client, fake_pool):
    client = make_client(fake_pool, api_token="s3cret-token-for-tests", max_body_bytes=4096)
    auth = {"authorization": "Bearer s3cret-token-for-tests", "content-type": "application/json"}
    cases = [
        ({"content-type": "application/json"}, json.dumps(GOOD), 401),                      # guard: no token
        ({**auth, "origin": "http://evil.example"}, json.dumps(GOOD), 403),                 # guard: foreign Origin
        ({**auth, "host": "evil.example"}, json.dumps(GOOD), 400),                          # guard: Host
        (auth, json.dumps({**GOOD, "view": {"azimuth": 1, "x": "a" * 5000}}), 413),         # body limit (Content-Length)
        (auth, '{"dataset": "cthead", "view": ' + "[" * 70 + "]" * 70 + "}", 422),         # JSON depth
    ]
    fp = fast_path(client)
    for headers, body, status in cases:
        r = client.post("/render", content=body, headers=headers)
        assert r.status_code == status, (status, r.text)
        assert r.json()["error"]["message"]
    assert fp.served == 0
    deep = client.post("/render", content=cases[-1][1], headers=auth).json()["error"]
    assert deep["field"] == "view" and "nested deeper than" in deep["message"]
    r = client.post("/render", content=json.dumps(GOOD), headers=auth)
    assert r.status_code == 200 and fp.served == 1
    text = client.get("/metrics", headers=auth).text
    assert 'shearwater_http_requests_total{method="POST",route="/render",status="200"} 1.0' in text
    for status in ("400", "401", "403", "413", "422"):  # refused before routing, as the metrics layer counts them
        assert f'shearwater_http_requests_total{{method="POST",route="unmatched",status="{status}"}}' in text, status
    assert 'shearwater_http_request_duration_seconds_count{route="/render"}' in text


def test_a_chunked_body_past_the_limit_is_the_body_limits_413(make_client, fake_pool):
    client = make_client(fake_pool, max_body_bytes=1024)

    def chunks():
        yield b'{"dataset": "cthead", "pad": "'
        for _ in range(8):
            yield b"x" * 512
        yield b'"}'

    r = client.post("/render", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.json()["error"]["code"] == "too_large"
    assert fast_path(client).served == 0


def test_a_full_queue_is_the_load_shedding_layers_503(make_client, fake_pool):
    client = make_client(fake_pool, busy_answer_delay_s=0)

    class Full:
        def queue_full(self, extra=0):
            return "full (limit 1)"

    client.app.state.services.pool = Full()
    r = post(client, "/render", GOOD)
    assert r.status_code == 503 and r.headers["retry-after"] == "1" and "limit 1" in r.json()["error"]["message"]
    assert fast_path(client).served == 0 and fake_pool.render_times == []
