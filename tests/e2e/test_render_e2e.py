# test_render_e2e.py: POST /render and friends against the real pool, started by the real supervisor.
from __future__ import annotations

import asyncio
import base64
import io
import json
import os
import subprocess
import tempfile
import time

import httpx
import nibabel as nib
import numpy as np
import pytest
import zmq
import zmq.asyncio
from PIL import Image

from app.names import METHODS
from tests.conftest import DATA, load_vectors
from tests.e2e.conftest import RANKS, SWRENDER

pytestmark = pytest.mark.e2e


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))


def cli_render(tmp, azimuth, elevation, size, tf) -> np.ndarray:
    out = os.path.join(tmp, "cli.png")
    subprocess.run([str(SWRENDER), str(DATA / "cthead.json"), "--azimuth", str(azimuth), "--elevation", str(elevation),
                    "--size", f"{size[0]}x{size[1]}", "--tf", tf, "--out", out], check=True, capture_output=True)
    return pixels(open(out, "rb").read())


def test_health_reports_the_pool(service):
    h = service.health()
    assert h["status"] == "ok" and h["pool"]["state"] == "up" and h["pool"]["ranks"] == RANKS
    assert h["pool"]["managed"] and h["pool"]["pid"]
    assert len(service.rank_pids()) == RANKS


@pytest.mark.parametrize("azimuth,elevation,size,tf", [
    (30, 20, (96, 80), "ct-bone"), (120, -35, (80, 96), "ct-skin"), (0, 0, (64, 64), "linear-grey"),
    (-75, 60, (101, 67), "ct-soft-tissue"),
])
def test_render_equals_the_cli(service, azimuth, elevation, size, tf):
    body = {"dataset": "cthead", "view": {"azimuth": azimuth, "elevation": elevation}, "width": size[0],
            "height": size[1], "transfer_function": tf, "method": "1d", "quality": {"ert": 1.0}, "format": "png"}
    with service.http() as c:
        r = c.post("/render", json=body)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    got = pixels(r.content)
    with tempfile.TemporaryDirectory() as tmp:
        want = cli_render(tmp, azimuth, elevation, size, tf)
    assert got.shape == want.shape
    assert np.array_equal(got, want), f"{np.count_nonzero(np.any(got != want, axis=2))} pixels differ"
    assert got[..., :3].max() > 0  # not an empty frame


@pytest.mark.parametrize("method", METHODS)
def test_every_method_renders(service, method):
    with service.http() as c:
        r = c.post("/render?metadata=true", json={"dataset": "cthead", "view": {"azimuth": 40, "elevation": 15},
                                                  "width": 64, "height": 64, "transfer_function": "ct-bone",
                                                  "method": method})
    assert r.status_code == 200, r.text
    meta = r.json()["metadata"]
    assert meta["width"] == 64 and meta["partition"]["method"]
    for stage in ("render", "warp", "composite", "total"):
        assert stage in meta["timings_ms"]


def test_formats_and_server_timing(service):
    base = {"dataset": "cthead", "width": 48, "height": 32, "transfer_function": "ct-bone"}
    with service.http() as c:
        jpeg = c.post("/render", json={**base, "format": "jpeg", "jpeg_quality": 80})
        raw = c.post("/render", json={**base, "format": "raw"})
    assert jpeg.headers["content-type"] == "image/jpeg"
    assert Image.open(io.BytesIO(jpeg.content)).size == (48, 32)
    assert raw.headers["content-type"] == "application/octet-stream" and len(raw.content) == 48 * 32 * 4
    timing = jpeg.headers["server-timing"]
    for stage in ("render", "warp", "composite", "encode", "total", "queue", "pool", "server"):
        assert f"{stage};dur=" in timing


BAD = [
    ('{"dataset": "cthead", "view": {"azimuth": NaN}}', 422, "view.azimuth"),
    ('{"dataset": "cthead", "view": {"elevation": Infinity}}', 422, "view.elevation"),
    ('{"dataset": "cthead", "width": -4}', 422, "width"),
    ('{"dataset": "cthead", "width": 100000, "height": 100000}', 422, "width"),
    ('{"dataset": "no_such_volume"}', 404, "dataset"),
    ('{"dataset": "cthead", "method": "magic"}', 422, "method"),
    ('{"dataset": "cthead", "transfer_function": "no-such-preset"}', 404, "transfer_function"),
    ('{"dataset": "cthead", "method": "2d", "grid": [3, 7]}', 422, "grid"),
    ('{"dataset": "cthead", ', 400, "body"),
]


def test_bad_inputs_get_4xx_naming_the_field_and_the_service_keeps_serving(service):
    generation = service.health()["pool"]["generation"]
    with service.http() as c:
        for text, status, field in BAD:
            r = c.post("/render", content=text, headers={"Content-Type": "application/json"})
            assert r.status_code == status, (text, r.text)
            assert r.json()["error"]["field"] == field, (text, r.json())
        files = {"file": ("scan.raw", b"\0" * 64), "sidecar": ("s.json", b'{"dims": [4, 4, 4], "dtype": "uint8"}')}
        r = c.post("/datasets", files=files, data={"name": "../../etc/evil"})
        assert r.status_code == 422 and r.json()["error"]["field"] == "name"
        r = c.post("/datasets", files={"file": ("big.raw", b"\0" * (5 * 1024 * 1024))})
        assert r.status_code == 413 and r.json()["error"]["field"] == "file"
        r = c.post("/render", json={"dataset": "cthead", "width": 32, "height": 32})
        assert r.status_code == 200
    assert service.health()["pool"]["generation"] == generation  # no restart was needed


def test_a_pool_error_reply_maps_to_http(service):
    """A data set whose file is broken: only the pool can tell (bad_dataset -> 422 naming the data set)."""
    service.upload_dir.mkdir(parents=True, exist_ok=True)
    (service.upload_dir / "broken.u8.raw").write_bytes(b"\0" * 10)
    (service.upload_dir / "broken.json").write_text(json.dumps(
        {"file": "broken.u8.raw", "dims": [4, 4, 4], "dtype": "uint8"}))
    with service.http() as c:
        r = c.post("/render", json={"dataset": "broken", "width": 16, "height": 16})
        assert r.status_code == 422, r.text
        assert r.json()["error"]["code"] == "bad_dataset" and r.json()["error"]["field"] == "dataset"
        assert c.post("/render", json={"dataset": "cthead", "width": 16, "height": 16}).status_code == 200


def test_upload_nifti_then_render_it(service):
    x, y, z = np.meshgrid(*[np.linspace(-1, 1, 32)] * 3, indexing="ij")
    sphere = (200 * (x * x + y * y + z * z < 0.6)).astype(np.uint8)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "sphere.nii.gz")
        nib.save(nib.Nifti1Image(sphere, np.eye(4)), path)
        data = open(path, "rb").read()
    with service.http() as c:
        r = c.post("/datasets", files={"file": ("sphere.nii.gz", data)}, headers={"X-Progress-Id": "e2esphere01"})
        assert r.status_code == 201, r.text
        name = r.json()["dataset"]["name"]
        load_id = r.json()["load_progress_id"]
        deadline = time.monotonic() + 30
        while load_id and c.get(f"/progress/{load_id}").json()["state"] == "running" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert c.get(f"/progress/{load_id}").json()["state"] == "done"
        assert c.get("/progress/e2esphere01").json()["state"] == "done"
        r = c.post("/render", json={"dataset": name, "width": 64, "height": 64, "transfer_function": "linear-grey"})
        assert r.status_code == 200, r.text
        assert pixels(r.content)[..., :3].max() > 0
        listed = {d["name"]: d for d in c.get("/datasets").json()["datasets"]}
        assert listed[name]["origin"] == "uploaded" and listed[name]["resident"] in (True, False)


def test_metrics_count_renders_per_stage(service):
    with service.http() as c:
        c.post("/render", json={"dataset": "cthead", "width": 32, "height": 32})
        text = c.get("/metrics").text
    for stage in ("render", "warp", "composite", "total", "queue"):
        assert f'shearwater_render_stage_duration_seconds_count{{stage="{stage}"}}' in text
    assert "shearwater_pool_up 1.0" in text and f"shearwater_pool_ranks {float(RANKS)}" in text


def _matches(expect: dict, reply: dict) -> None:
    for key, value in expect.items():
        if key == "error":
            assert reply["error"]["code"] == value["code"], reply
            assert reply["error"].get("field") == value["field"], reply
            assert value["message_contains"] in reply["error"]["message"], reply
        else:
            assert reply.get(key) == value, (key, reply)


def test_pool_answers_every_vector(service):
    """Our own DEALER next to the server's: every proto/vectors request gets the expected reply."""
    async def run():
        ctx = zmq.asyncio.Context()
        sock = ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(service.endpoint)
        try:
            for vector in load_vectors():
                request = dict(vector["request"])
                request.setdefault("id", f"vec-{vector['name']}")  # a vector's own id is part of what it checks
                await sock.send_multipart([b"", json.dumps(request).encode()])
                frames = await asyncio.wait_for(sock.recv_multipart(), 30)
                assert frames[0] == b""
                reply = json.loads(frames[1])
                assert reply.get("id") == request["id"] or (not reply["ok"] and reply.get("id") is None), vector["name"]
                _matches(vector["expect"], reply)
                if reply.get("ok") and reply.get("type") == "render":
                    assert len(frames) == 3, vector["name"]
                    if reply["format"] == "raw":
                        assert len(frames[2]) == reply["width"] * reply["height"] * 4
                    else:
                        assert Image.open(io.BytesIO(frames[2])).size == (reply["width"], reply["height"])
        finally:
            sock.close()
            ctx.term()
    asyncio.run(run())


def test_waiting_renders_go_one_per_rank_with_the_same_pixels(service):
    """Requests that wait together form frame-parallel batches (swpool --frame-batches, on by
    default): each rank renders one alone, and every batched frame equals the same request
    rendered by the whole pool."""
    def body(azimuth):
        return {"dataset": "cthead", "view": {"azimuth": azimuth, "elevation": 20}, "width": 160, "height": 128,
                "transfer_function": "ct-bone", "format": "raw"}

    async def burst(azimuths):
        async with httpx.AsyncClient(base_url=service.url, timeout=60) as c:
            return await asyncio.gather(*[c.post("/render?metadata=true", json=body(a)) for a in azimuths])

    with service.http() as c:
        assert c.post("/render", json=body(0)).status_code == 200  # classified, all three axes encoded
    batched = {}
    for burst_no in range(5):  # the pool is busy with the first while the others arrive: batches form at once
        azimuths = [burst_no * 45 + 7 * n for n in range(8)]
        for a, r in zip(azimuths, asyncio.run(burst(azimuths))):
            assert r.status_code == 200, r.text
            meta = r.json()["metadata"]
            if "batch" in meta:
                assert meta["batch"]["frames"] >= 2 and 0 <= meta["batch"]["slot"] < RANKS
                assert len(meta["ranks"]) == 1  # one rank rendered it
                batched[a] = base64.b64decode(r.json()["image_base64"])
        if len(batched) >= 4:
            break
    assert batched, "8 requests at once formed no batch in 5 bursts"
    with service.http() as c:  # the same requests one at a time: every rank on each
        for a, image in batched.items():
            r = c.post("/render?metadata=true", json=body(a))
            assert "batch" not in r.json()["metadata"]
            assert base64.b64decode(r.json()["image_base64"]) == image, f"azimuth {a}: batched frame differs"
