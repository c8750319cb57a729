# test_estimate_e2e.py: the per-frame error estimate through the real service and pool (docs/estimate.md):
# pending on the first frame, a finite estimated_rmse once rank 0's background calibration is done, and
# quality.max_rmse changing the setting used (which every rank renders: the image equals an explicit render of it).
from __future__ import annotations

import math
import time

import numpy as np
import pytest

pytestmark = pytest.mark.e2e

CALIBRATION_WAIT_S = 120  # a calibration of CThead takes about 1.5 s of one core; at idle priority a busy host delays it


def render(c, **quality) -> tuple[dict, np.ndarray]:
    body = {"dataset": "cthead", "view": {"azimuth": 35, "elevation": 15}, "width": 96, "height": 96,
            "transfer_function": "ct-bone", "method": "1d", "format": "float", "background": None, "quality": quality}
    r = c.post("/render?metadata=true", json=body)
    assert r.status_code == 200, r.text
    import base64
    out = r.json()
    img = np.frombuffer(base64.b64decode(out["image_base64"]), np.float32).reshape(96, 96, 4)
    return out["metadata"], img


def test_estimate_becomes_ready_and_max_rmse_picks_the_setting(service):
    with service.http() as c:
        first, _ = render(c, max_rmse=200)
        assert first["estimate"] == "pending" and first["estimated_rmse"] is None, first
        assert first["quality_choice"] == "pending"
        assert first["quality_used"] == {"ert": 1.0, "min_opacity": 0.0, "slice_samples": 1, "mode": "still"}, \
            "exact until calibrated"
        deadline = time.monotonic() + CALIBRATION_WAIT_S
        meta = first
        while meta["estimate"] == "pending" and time.monotonic() < deadline:
            time.sleep(1.5)  # the worker renders only after 500 ms without a request (EstimatorOptions::quiet)
            meta, _ = render(c)
        assert meta["estimate"] == "ready", f"no calibration within {CALIBRATION_WAIT_S} s: {meta}"
        exact = meta["estimated_rmse"]
        assert math.isfinite(exact) and 1.0 < exact < 30.0, meta  # CThead bone: about 8 (docs/quality.md)
        # A lax bound: the fastest calibrated setting, which is not the exact one.
        lax, lax_img = render(c, max_rmse=200)
        assert lax["quality_choice"] == "met" and lax["estimate"] == "ready"
        used = lax["quality_used"]
        assert (used["ert"], used["min_opacity"]) != (1.0, 0.0), lax
        assert lax["estimated_rmse"] <= 200
        # Every rank rendered the chosen setting: the image is an explicit request's for it.
        _, explicit = render(c, ert=used["ert"], min_opacity=used["min_opacity"], slice_samples=used["slice_samples"])
        assert np.array_equal(lax_img, explicit)
        # A bound nothing meets: the most accurate setting, flagged.
        strict, _ = render(c, max_rmse=0.01)
        assert strict["quality_choice"] == "unmet" and strict["estimated_rmse"] <= exact + 1e-9
