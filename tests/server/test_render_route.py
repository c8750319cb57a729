# test_render_route.py: POST /render with an injected pool: images, timings, metadata, every bad input, pool failures.
from __future__ import annotations

import asyncio
import base64
import io
import json
import sys
import time

import httpx
import jsonschema
import pytest
from PIL import Image

from app.api.deps import get_pool
from app.main import create_app
from app.api.routes.render import metadata_json
from app.models import RenderJsonResponse, RenderRequest
from app.render_service import RenderResult, render
from tests.conftest import PROTO, REPO, FakePool, test_settings

GOOD = {"dataset": "cthead", "view": {"azimuth": 30, "elevation": 20}, "width": 64, "height": 48,
        "transfer_function": "ct-bone", "method": "1d", "format": "png"}
REQUEST_SCHEMA = json.loads((PROTO / "schema" / "request.json").read_text())


def with_(**changes):
    body = json.loads(json.dumps(GOOD))
    for key, value in changes.items():
        if "__" in key:
            outer, inner = key.split("__")
            body.setdefault(outer, {})[inner] = value
        else:
            body[key] = value
    return body


def test_png_with_content_type_and_server_timing(client):
    r = client.post("/render", json=GOOD)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    img = Image.open(io.BytesIO(r.content))
    assert img.size == (64, 48)
    timing = r.headers["server-timing"]
    for stage in ("repartition", "render", "warp", "composite", "encode", "total", "queue", "pool", "server"):
        assert f"{stage};dur=" in timing
    assert r.headers["x-image-width"] == "64" and r.headers["x-image-height"] == "48"


@pytest.mark.parametrize("fmt,ctype", [("jpeg", "image/jpeg"), ("raw", "application/octet-stream")])
def test_other_formats(client, fmt, ctype):
    r = client.post("/render", json=with_(format=fmt))
    assert r.status_code == 200
    assert r.headers["content-type"] == ctype
    if fmt == "raw":
        assert len(r.content) == 64 * 48 * 4
    else:
        assert Image.open(io.BytesIO(r.content)).size == (64, 48)


def test_forwards_a_complete_schema_valid_header(client, fake_pool):
    client.post("/render", json={"dataset": "cthead"})
    header = fake_pool.requests[-1]
    header = {**header, "id": "x"}
    jsonschema.validate(header, REQUEST_SCHEMA)
    assert header["v"] == 1 and header["type"] == "render"
    for key in ("view", "width", "height", "transfer_function", "method", "quality", "background", "format"):
        assert key in header
    assert header["background"] == [0, 0, 0]          # swrender's default: black
    assert header["quality"] == {"ert": 1.0, "min_opacity": 0.0, "mode": "still"}  # exact


def test_metadata_as_json(client):
    r = client.post("/render?metadata=true", json=GOOD)
    assert r.status_code == 200
    body = r.json()
    meta = body["metadata"]
    assert meta["timings_ms"]["render"] == 2.0
    assert meta["partition"]["method"] == "1d"
    assert set(meta["server_ms"]) == {"queue", "pool", "server"}
    assert len(meta["ranks"]) == 2
    assert Image.open(io.BytesIO(base64.b64decode(body["image_base64"]))).size == (64, 48)
    r2 = client.post("/render", json=GOOD, headers={"Accept": "application/json"})
    assert r2.json()["metadata"]["width"] == 64


RAW_BAD = [  # body text (not JSON-serializable by httpx: NaN, Infinity), field
    ('{"dataset": "cthead", "view": {"azimuth": NaN}}', "view.azimuth"),
    ('{"dataset": "cthead", "view": {"elevation": Infinity}}', "view.elevation"),
    ('{"dataset": "cthead", "view": {"roll": -Infinity}}', "view.roll"),
    ('{"dataset": "cthead", "view": {"azimuth": 1e400}}', "view.azimuth"),
    ('{"dataset": "cthead", "view": {"zoom": NaN}}', "view.zoom"),
]

BAD = [  # body, status, field, words in the message
    (with_(view__azimuth="NaN"), 422, "view.azimuth", "finite"),
    (with_(view__azimuth="30"), 422, "view.azimuth", "finite"),
    (with_(view__azimuth=2e6), 422, "view.azimuth", "1e+06"),
    (with_(width=-1), 422, "width", "8192"),
    (with_(height=-5), 422, "height", "8192"),
    (with_(width=0), 422, "width", "8192"),
    (with_(width=100000, height=100000), 422, "width", "8192"),
    (with_(width=64.5), 422, "width", "integer"),
    (with_(width=True), 422, "width", "integer"),
    (with_(view__zoom=0), 422, "view.zoom", "[0.001, 1000]"),
    (with_(method="magic"), 422, "method", "slice"),
    (with_(format="gif"), 422, "format", "png"),
    (with_(transfer_function="no-such-preset"), 404, "transfer_function", "ct-bone"),
    (with_(transfer_function={"opacity": [[0.5, 2.0]]}), 422, "transfer_function", "opacity[0]"),
    (with_(transfer_function={"opactiy": []}), 422, "transfer_function", "opactiy"),
    (with_(dataset="no_such_volume"), 404, "dataset", "no_such_volume"),
    (with_(dataset="../etc/passwd"), 422, "dataset", "path"),
    (with_(dataset="/etc/passwd"), 422, "dataset", "path"),
    ({k: v for k, v in GOOD.items() if k != "dataset"}, 422, "dataset", "required"),
    (with_(colour="red"), 422, "colour", "unknown"),
    (with_(view__pan=3), 422, "view.pan", "unknown"),
    (with_(quality={"ert": 0}), 422, "quality.ert", "(0, 1]"),
    (with_(quality={"min_opacity": 1}), 422, "quality.min_opacity", "[0, 1)"),
    (with_(quality={"mode": "fast"}), 422, "quality.mode", "still"),
    (with_(background=[0, 0, 2]), 422, "background[2]", "1"),
    (with_(background=[0, 0]), 422, "background", "3"),
    (with_(grid=[3, 7], method="2d"), 422, "grid", "ranks"),
    (with_(grid=[0, 2], method="2d"), 422, "grid[0]", ">= 1"),
    (with_(jpeg_quality=101), 422, "jpeg_quality", "[1, 100]"),
    (with_(shading="yes"), 422, "shading", "true or false"),
    (with_(view__rotation=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), 422, "view.rotation", "orthonormal"),
    (with_(view__rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), 422, "view.rotation", "determinant"),
    (with_(view__rotation=[[1, 0], [0, 1]]), 422, "view.rotation", "3x3"),
    ([1, 2, 3], 422, None, "object"),
]


@pytest.mark.parametrize("text,field", RAW_BAD)
def test_non_finite_numbers_are_rejected(client, fake_pool, text, field):
    r = client.post("/render", content=text, headers={"Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    assert r.json()["error"]["field"] == field
    assert "finite" in r.json()["error"]["message"]
    assert fake_pool.requests == []


@pytest.mark.parametrize("body,status,field,words", BAD)
def test_bad_inputs_name_the_field(client, fake_pool, body, status, field, words):
    r = client.post("/render", json=body)
    assert r.status_code == status, r.text
    err = r.json()["error"]
    assert err["field"] == field
    assert words in err["message"], err["message"]
    assert fake_pool.requests == []          # never reached the pool
    assert client.post("/render", json=GOOD).status_code == 200  # and the service keeps serving


def test_malformed_json_is_400_naming_the_body(client):
    r = client.post("/render", content=b'{"dataset": "cthead", ', headers={"Content-Type": "application/json"})
    assert r.status_code == 400
    assert r.json()["error"]["field"] == "body"
    assert "JSON" in r.json()["error"]["message"]
    assert client.post("/render", json=GOOD).status_code == 200


def test_oversize_json_body_is_413(make_client, fake_pool):
    client = make_client(fake_pool, max_body_bytes=1000)
    r = client.post("/render", content=b"{" + b" " * 2000 + b"}", headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    assert r.json()["error"]["field"] == "body"
    assert client.post("/render", json=GOOD).status_code == 200


def test_pixel_budget_from_settings(make_client, fake_pool):
    client = make_client(fake_pool, max_pixels=1000)
    r = client.post("/render", json=with_(width=100, height=100))
    assert r.status_code == 422
    assert r.json()["error"]["field"] == "width" and "max_pixels" in r.json()["error"]["message"]


@pytest.mark.parametrize("code,status", [("invalid_request", 422), ("not_found", 404), ("bad_dataset", 422),
                                         ("internal", 500), ("something_new", 500)])
def test_pool_errors_map_to_http(client, fake_pool, code, status):
    fake_pool.error = {"code": code, "field": "dataset", "message": f"pool says {code}"}
    r = client.post("/render", json=GOOD)
    assert r.status_code == status
    assert r.json()["error"]["field"] == "dataset"
    expected = f'unknown data set "{GOOD["dataset"]}"' if code == "not_found" else f"pool says {code}"  # test_errors
    if status == 500:  # an internal error's text (a C++ exception's) stays in the log
        expected = "the pool failed on this request (an internal error"
        assert "pool says" not in r.text
    assert r.json()["error"]["message"].startswith(expected)
    assert client.post("/render", json=GOOD).status_code == 200


def test_unavailable_pool_is_503_with_retry_after(client, fake_pool):
    fake_pool.state_ = "restarting"
    r = client.post("/render", json=GOOD)
    assert r.status_code == 503
    assert r.headers["retry-after"] == "3"
    assert r.json()["error"]["code"] == "unavailable"
    fake_pool.state_ = "up"
    assert client.post("/render", json=GOOD).status_code == 200


def test_busy_pool_is_503_retry_soon(client, fake_pool):
    fake_pool.busy = True
    r = client.post("/render", json=GOOD)
    assert r.status_code == 503 and r.headers["retry-after"] == "1"


def test_a_hung_pool_never_leaves_the_request_hanging(make_client, fake_pool):
    fake_pool.hang = True
    client = make_client(fake_pool, request_timeout_s=0.2)
    t0 = time.monotonic()
    r = client.post("/render", json=GOOD)
    assert r.status_code == 504
    assert r.json()["error"]["code"] == "timeout"
    assert time.monotonic() - t0 < 3.0
    fake_pool.hang = False
    assert client.post("/render", json=GOOD).status_code == 200


async def test_slow_renders_do_not_block_the_server(tmp_path):
    """Five renders against a pool that takes 0.3 s each overlap (nothing blocks the event loop),
    and /health answers while they wait."""
    pool = FakePool(delay=0.3)
    app = create_app(test_settings(tmp_path))
    app.dependency_overrides[get_pool] = lambda: pool
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://testserver") as c:
        t0 = time.monotonic()
        renders = [asyncio.create_task(c.post("/render", json=GOOD)) for _ in range(5)]
        await asyncio.sleep(0.05)
        health = await c.get("/health")
        health_s = time.monotonic() - t0
        results = await asyncio.gather(*renders)
        total = time.monotonic() - t0
    assert all(r.status_code == 200 for r in results)
    assert health.status_code == 200 and health_s < 0.6
    assert total < 1.2  # 5 x 0.3 s in sequence would be 1.5 s


def test_the_dataset_check_does_not_rescan_and_sees_a_removed_file(client, tmp_path, monkeypatch):
    """A render of a known name costs one stat, not a scan of the data folders; a sidecar removed
    since the last scan is a 404 at once."""
    vol = bytes(8 * 6 * 4)
    sidecar = {"file": "x.raw", "dims": [8, 6, 4], "dtype": "uint8", "endianness": "little", "spacing": [1, 1, 1]}
    r = client.post("/datasets", data={"name": "tiny"}, files={"file": ("tiny.raw", vol, "application/octet-stream"),
                                                                "sidecar": ("tiny.json", json.dumps(sidecar).encode())})
    assert r.status_code == 201, r.text
    catalog = client.app.state.services.catalog
    assert client.post("/render", json=with_(dataset="tiny")).status_code == 200
    scans = []
    real_scan = catalog.scan
    monkeypatch.setattr(catalog, "scan", lambda: scans.append(1) or real_scan())
    monkeypatch.setattr("app.catalog.CACHE_S", 0.0)  # any find() would rescan now
    for _ in range(3):
        assert client.post("/render", json=with_(dataset="tiny")).status_code == 200
    assert scans == []
    (tmp_path / "uploads" / "tiny.json").unlink()
    r = client.post("/render", json=with_(dataset="tiny"))
    assert r.status_code == 404 and r.json()["error"]["field"] == "dataset"


async def test_server_timing_server_starts_when_the_request_arrives(tmp_path, fake_pool):
    """render(started=...) counts from the request's arrival in the app (the route passes the time the
    metrics middleware took), so `server` includes body parsing and validation, not only render()."""
    services = create_app(test_settings(tmp_path)).state.services
    req = RenderRequest.model_validate(GOOD)
    result = await render(req, pool=fake_pool, catalog=services.catalog, settings=services.settings,
                          metrics=services.metrics, started=time.perf_counter() - 0.5)
    assert result.metadata["server_ms"]["server"] >= 500.0
    assert "server;dur=5" in result.server_timing


def test_metadata_body_equals_the_model_dump():
    """The hand-spliced ?metadata=true body is what RenderJsonResponse would serialise."""
    meta = {"width": 2, "height": 1, "format": "raw", "content_type": "application/octet-stream", "ranks": 2,
            "timings_ms": {"render": 1.5, "extra_stage": 0.25}, "server_ms": {"server": 2.0}, "note": "é"}
    result = RenderResult(image=bytes(range(8)), content_type="application/octet-stream", metadata=meta,
                          server_timing="")
    expected = RenderJsonResponse(metadata=meta, image_base64=base64.b64encode(result.image).decode())
    assert json.loads(metadata_json(result)) == expected.model_dump(mode="json")


class BatchingPool(FakePool):
    """Answers as a pool serving frame-parallel batches does (engine.cpp: the reply's `batch`)."""

    async def request(self, header, **kwargs):
        reply = await super().request(header, **kwargs)
        if header["type"] == "render" and len(self.requests) % 2 == 0:
            reply.header["batch"] = {"frames": 2, "slot": 1}
        return reply


def test_a_batched_frame_says_its_batch_in_server_timing(make_client):
    """`batch;desc="frames/slot"` for a frame one rank rendered alone in a batch (what scripts/loadtest.py
    counts), nothing for a frame the ranks rendered together."""
    sys.path.insert(0, str(REPO / "scripts"))
    import loadtest
    client = make_client(BatchingPool())
    first, second = client.post("/render", json=GOOD), client.post("/render", json=GOOD)
    assert first.status_code == second.status_code == 200
    assert "batch" not in first.headers["server-timing"] and loadtest.batch_of(first.headers["server-timing"]) is None
    assert 'batch;desc="2/1"' in second.headers["server-timing"]
    assert loadtest.batch_of(second.headers["server-timing"]) == [2, 1]
    assert loadtest.parse_server_timing(second.headers["server-timing"])["render"] > 0  # the durations as before
    summary = loadtest.batch_summary([{"batch": None}, {"batch": [2, 1]}, {"batch": [2, 0]}, {"batch": [3, 2]}])
    assert summary == {"frames": 4, "batched": 3, "together": 1, "batched_fraction": 0.75,
                       "frames_by_batch_size": {"2": 2, "3": 1}, "frames_by_rank": {"0": 1, "1": 1, "2": 1}}
