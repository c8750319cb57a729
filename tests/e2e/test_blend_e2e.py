# test_blend_e2e.py: blend modes mip, minip and average through the real service and pool (issue 12),
# against the projection computed directly with numpy, on a phantom and on CThead.
from __future__ import annotations

import gzip
import json
import math

import numpy as np
import pytest

from app.names import BLEND_MODES
from tests.conftest import DATA
from tests.server.test_datasets_route import raw_upload

pytestmark = pytest.mark.e2e

# normalized-domain TFs: what each mode shows (minip: the low values; average: the low middle).
TF_HIGH = {"domain": "normalized", "opacity": [[0, 0], [0.25, 0], [0.5, 0.7], [1, 1]],
           "color": [[0, 1, 0, 0], [0.5, 0, 1, 0], [1, 0, 0, 1]]}
TF_LOW = {"domain": "normalized", "opacity": [[0, 0.9], [0.3, 0.4], [0.45, 0]],
          "color": [[0, 1, 1, 0], [0.5, 0, 1, 1], [1, 1, 0, 1]]}
TF_MEAN = {"domain": "normalized", "opacity": [[0, 0], [0.08, 0], [0.3, 0.8], [1, 1]],
           "color": [[0, 1, 0, 0], [0.2, 0, 1, 0], [1, 0, 0, 1]]}
TF_OF = {"mip": TF_HIGH, "minip": TF_LOW, "average": TF_MEAN}
PROJECT = {"mip": lambda v: v.max(axis=2), "minip": lambda v: v.min(axis=2), "average": lambda v: v.mean(axis=2)}
PROJECTIONS = [m for m in BLEND_MODES if m != "composite"]  # each needs its TF_OF and PROJECT


def classify(tf: dict, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Opacity and straight colour of normalized values t (the TF's piecewise-linear points)."""
    op = np.array(tf["opacity"], float)
    col = np.array(tf["color"], float)
    alpha = np.interp(t, op[:, 0], op[:, 1])
    rgb = np.stack([np.interp(t, col[:, 0], col[:, 1 + k]) for k in range(3)], axis=-1)
    return alpha, rgb


def render(c, dataset: str, mode: str, tf: dict, nx: int, ny: int) -> np.ndarray:
    # Azimuth 0, elevation 0 looks along z; at zoom sqrt(2) an nx x ny image of a volume whose largest
    # extent is x (= y) puts pixel (c, r) on the ray through voxels (c, ny - 1 - r, z).
    body = {"dataset": dataset, "view": {"azimuth": 0, "elevation": 0, "zoom": math.sqrt(2)}, "width": nx,
            "height": ny, "transfer_function": tf, "blend": mode, "format": "float", "background": None}
    r = c.post("/render", json=body)
    assert r.status_code == 200, r.text
    return np.frombuffer(r.content, np.float32).reshape(ny, nx, 4)


def check_projection(c, dataset: str, vol: np.ndarray, mode: str) -> None:
    """vol is indexed [x, y, z]; the image must be the classified projection of its columns."""
    tf = TF_OF[mode]
    nx, ny = vol.shape[0], vol.shape[1]
    img = render(c, dataset, mode, tf, nx, ny)
    lo, hi = float(vol.min()), float(vol.max())
    proj = PROJECT[mode](vol.astype(np.float64))            # [x, y]
    alpha, rgb = classify(tf, (proj - lo) / (hi - lo))
    want_a = alpha.T[::-1]                                   # rows from the top: y = ny - 1 - r
    want_rgb = rgb.transpose(1, 0, 2)[::-1]
    got_a, got_rgb = img[..., 3], img[..., :3]
    assert (want_a > 0.05).sum() > nx * ny / 20, f"{mode}: the projection must show"
    # Up to the renderer's resampling: the sample positions are the voxel centres to
    # within the rounding of the zoom (1e-7 of a voxel), and the TF is read from its
    # table of one class per integer value, linearly between classes: exact at mip's and
    # minip's integer values, off by at most a quarter class times the TF's steepest
    # slope at average's fractional means (a breakpoint between two integers).
    # Classes placed for the TF (float data, integer data of more than 4096 values): a voxel takes its nearest
    # class's value, and the classes sit at most a few thousandths of the range apart where the TF changes.
    tol = 1e-3
    exact_classes = vol.dtype.kind in "ui" and hi - lo + 1 <= 4096
    if not exact_classes:
        tol = 3e-3
    elif mode == "average":
        pts = [np.array(tf["opacity"], float), np.array(tf["color"], float)]
        slope = max(np.abs(np.diff(p[:, 1:], axis=0) / np.diff(p[:, :1], axis=0)).max() for p in pts)
        tol += 0.25 * slope / (hi - lo)
    assert np.abs(got_a - want_a).max() <= tol, f"{mode}: alpha off by {np.abs(got_a - want_a).max()} > {tol}"
    seen = want_a > 1e-3
    assert np.abs(got_rgb[seen] - want_rgb[seen]).max() <= tol, f"{mode}: colour"


def blobs(nx: int, ny: int, nz: int) -> np.ndarray:
    x, y, z = np.meshgrid((np.arange(nx) + 0.5) / nx, (np.arange(ny) + 0.5) / ny, (np.arange(nz) + 0.5) / nz,
                          indexing="ij")
    v = np.zeros((nx, ny, nz))
    for cx, cy, cz, r, peak in [(0.3, 0.4, 0.5, 0.3, 200), (0.6, 0.55, 0.3, 0.25, 250), (0.5, 0.7, 0.6, 0.2, 160)]:
        d = np.sqrt((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / r
        v += np.where(d < 1, peak * (1 - d), 0)
    v = np.minimum(v + 20, 255)        # air at 20
    v[4:10, 30:38, :] = 120            # a rod through every slice: what minip shows
    return v.astype(np.uint8)


@pytest.mark.parametrize("mode", PROJECTIONS)
def test_projections_of_a_phantom_equal_numpy(service, mode):
    vol = blobs(48, 48, 20)
    with service.http() as c:
        r = c.post("/datasets", files=raw_upload(vol, spacing=[1, 1, 1]), data={"name": "blendphantom"})
        assert r.status_code in (201, 409), r.text
        name = r.json()["dataset"]["name"] if r.status_code == 201 else "blendphantom"
        check_projection(c, name, vol, mode)


def cthead() -> np.ndarray:
    meta = json.loads((DATA / "cthead.json").read_text())
    raw = gzip.decompress((DATA / meta["file"]).read_bytes())
    return np.frombuffer(raw, "<u2").reshape(meta["dims"][::-1]).transpose(2, 1, 0)  # [x, y, z]


@pytest.mark.parametrize("mode", PROJECTIONS)
def test_projections_of_cthead_equal_numpy(service, mode):
    with service.http() as c:
        check_projection(c, "cthead", cthead(), mode)


def test_unknown_blend_is_422_naming_the_field_and_the_modes(service):
    with service.http() as c:
        r = c.post("/render", json={"dataset": "cthead", "blend": "maximum", "width": 16, "height": 16})
    assert r.status_code == 422, r.text
    err = r.json()["error"]
    assert err["field"] == "blend" and "mip" in err["message"], err


GRADIENT = [[0, 0], [0.3, 0], [0.6, 1], [1, 1]]  # would hide the homogeneous regions in composite


def upload(c, vol: np.ndarray, name: str) -> str:
    r = c.post("/datasets", files=raw_upload(vol, spacing=[1, 1, 1]), data={"name": name})
    assert r.status_code in (201, 409), r.text
    return r.json()["dataset"]["name"] if r.status_code == 201 else name


@pytest.mark.parametrize("kind", ["float32", "uint16 full range"])
@pytest.mark.parametrize("mode", PROJECTIONS)
def test_projections_of_classes_placed_for_the_tf_equal_numpy(service, mode, kind):
    """Float data and integer data of more than 4096 values get classes placed for the TF: the projections
    still follow the values (average: the mean value, not the mean of the class indices)."""
    vol = blobs(48, 48, 20).astype(np.float64)
    vol = (vol * 0.013 - 0.7).astype(np.float32) if kind == "float32" else (vol * 257).astype(np.uint16)
    with service.http() as c:
        check_projection(c, upload(c, vol, "blendplaced" + vol.dtype.name), vol, mode)


@pytest.mark.parametrize("mode", PROJECTIONS)
def test_projections_ignore_gradient_opacity(service, mode, monkeypatch):
    """A TF with gradient_opacity (classes = value classes x gradient bins) projects as the TF without it."""
    monkeypatch.setitem(TF_OF, mode, {**TF_OF[mode], "gradient_opacity": GRADIENT})
    with service.http() as c:
        check_projection(c, upload(c, blobs(48, 48, 20), "blendphantom"), blobs(48, 48, 20), mode)
        if mode == "mip":
            check_projection(c, "cthead", cthead(), mode)
