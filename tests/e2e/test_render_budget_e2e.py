# test_render_budget_e2e.py (issue 10, reliability): the first renders of a fresh, slow upload must not get a healthy
# pool restarted as stuck. A render's budget was a flat render_timeout_s; the first frame of a 254 KiB gzip upload
# (512x512x1024) needed 19 s of repartition after its 57 s load, ran past 30 s on a busy host, and every client got
# 503 while the pool restarted. Here the same thing, scaled down: render_timeout_s 0.15 s and a 256^3 noise volume whose
# load takes a few seconds and whose first frame more than 0.1 s. The real service and the real pool. The volume is sized
# for a margin: 256^3's first frame took 419 ms on a quiet 2-core host in 2ac85d2's run, then 136 ms once the engine
# encoded only the axis in use (a clean-clone CI run failed the precondition below); 320^3 has twice its voxels.
from __future__ import annotations

import json

import numpy as np
import pytest

from tests.e2e.conftest import SWPOOL, start_service, stop_service

pytestmark = pytest.mark.e2e

N = 320  # voxels per side: 31 MiB of uint8 noise, every voxel visible (nothing skipped)
RENDER_TIMEOUT_S = 0.1  # the flat budget the first frame must outlast (it took 192-197 ms here on 320^3)


@pytest.fixture(scope="module")
def tight_budget(tmp_path_factory):
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    svc = start_service(tmp_path_factory.mktemp("budget"), SHEARWATER_RENDER_TIMEOUT_S=str(RENDER_TIMEOUT_S),
                        SHEARWATER_MAX_UPLOAD_BYTES=str(64 << 20), SHEARWATER_ESTIMATE="false")
    yield svc
    stop_service(svc)


def test_the_first_frames_of_a_slow_upload_do_not_restart_the_pool(tight_budget):
    service = tight_budget
    generation = service.health()["pool"]["generation"]
    volume = (np.random.default_rng(1).random((N, N, N)) * 255).astype(np.uint8).tobytes()
    with service.http(timeout=120) as c:
        up = c.post("/datasets", data={"name": "noise"},
                    files={"file": ("v.raw", volume), "sidecar": ("v.json", json.dumps({"dims": [N] * 3, "dtype": "uint8"}))})
        assert up.status_code == 201, up.text
        # At once, as a client would: queued behind the load the upload started, then the first frame.
        timings = []
        for azimuth in (0, 40, 100):
            r = c.post("/render", json={"dataset": "noise", "width": 64, "height": 64, "view": {"azimuth": azimuth}})
            assert r.status_code == 200, r.text[:300]
            timings.append(r.headers["server-timing"])
        load = c.get(f"/progress/{up.json()['load_progress_id']}").json()
        assert load["state"] == "done", load
    health = service.health()
    assert health["pool"]["generation"] == generation and health["pool"]["restarts"] == 0, (health["pool"], timings)
    first_total = float(timings[0].split("total;dur=")[1].split(",")[0])
    assert first_total > RENDER_TIMEOUT_S * 1000, \
        f"the first frame took {first_total:.0f} ms in the pool: within the flat budget, so it shows nothing ({timings})"
