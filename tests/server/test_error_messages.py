# test_error_messages.py: HTTP error bodies, /progress and 503 bodies carry no file-system paths, other data
# sets' names, command lines or raw process output (those go to the log).
from __future__ import annotations

import asyncio
import os
import stat

import httpx

from app.api.deps import get_pool
from app.errors import scrub
from app.main import create_app
from tests.conftest import test_settings

RENDER = {"dataset": "cthead", "width": 16, "height": 16}


def test_scrub_keeps_the_last_part_only():
    assert scrub("cannot read /srv/data/secret/cthead.u16.raw: short read") == "cannot read cthead.u16.raw: short read"
    assert scrub('open("/tmp/tmpab12/volume.nii") failed') == 'open("volume.nii") failed'
    assert scrub("width must be in [1, 8192] (got 100000)") == "width must be in [1, 8192] (got 100000)"
    assert scrub("see https://example.org/a/b and 1/2") == "see https://example.org/a/b and 1/2"


def test_nifti_error_has_no_path(client, tmp_path):
    broken = bytearray(400)
    broken[0:4] = (348).to_bytes(4, "little")
    broken[344:348] = b"n+1\0"
    broken[40:42] = (3).to_bytes(2, "little")  # dim[0] = 3 but every size 0
    r = client.post("/datasets", files={"file": ("x.nii", bytes(broken))})
    assert r.status_code in (413, 422) and r.json()["error"]["field"] == "file"
    for body in (r.text, client.get("/progress").text):
        assert str(tmp_path) not in body and "/tmp" not in body and ".incoming" not in body


def test_bad_dataset_from_the_pool_has_no_path(client, fake_pool):
    fake_pool.error = {"code": "bad_dataset", "field": "dataset",
                       "message": "cannot read /srv/private/volumes/cthead.u16.raw: 10 bytes short"}
    r = client.post("/render", json=RENDER)
    assert r.status_code == 422
    message = r.json()["error"]["message"]
    assert "/srv" not in message and "private" not in message and "cthead.u16.raw: 10 bytes short" in message


def test_not_found_from_the_pool_lists_no_other_dataset(client, fake_pool):
    fake_pool.error = {"code": "not_found", "field": "dataset",
                       "message": 'unknown dataset "cthead"; available: patient-0042-brain, secret-engine'}
    r = client.post("/render", json=RENDER)
    assert r.status_code == 404 and r.json()["error"]["field"] == "dataset"
    assert "patient" not in r.text and "secret" not in r.text and '"cthead"' in r.json()["error"]["message"]


async def test_503_and_progress_while_the_pool_is_down_show_no_command_or_output(tmp_path):
    """A 'pool' that prints a secret-looking line and exits: what clients see names neither it nor mpirun's line."""
    fake = tmp_path / "bin" / "fake-mpirun"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\necho 'ORTE_ERROR at /opt/secret/openmpi/lib: token=hunter2'\nexit 3\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    settings = test_settings(tmp_path, pool_autostart=True, mpirun=str(fake), swpool=fake, startup_timeout_s=2.0,
                             restart_backoff_max_s=0.2, pool_endpoint=f"ipc://{tmp_path}/p.sock")
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        services = app.state.services
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://testserver") as c:
            for _ in range(100):  # until a start has failed
                if services.pool.info().last_error:
                    break
                await asyncio.sleep(0.05)
            assert services.pool.info().last_error
            bodies = []
            r = await c.post("/render", json=RENDER)
            assert r.status_code == 503 and "retry-after" in r.headers
            bodies.append(r.text)
            h = await c.get("/health")
            assert h.status_code == 503
            bodies += [h.text, (await c.get("/progress")).text]
    for body in bodies:
        for secret in ("hunter2", "ORTE_ERROR", "/opt/secret", str(tmp_path), "-np", "--data-dir", "fake-mpirun"):
            assert secret not in body, (secret, body)
    assert "code 3" in bodies[1]  # what happened is still said
