# test_render_options_cli_e2e.py: swrender's issue-12 flags (--blend, --crop, --clip, a --tf file with
# gradient_opacity) render what POST /render renders with the same fields, pixel for pixel; and narrow TF features
# on float data through the service.
from __future__ import annotations

import io
import json
import subprocess

import numpy as np
import pytest
from PIL import Image

from tests.conftest import DATA
from tests.e2e.conftest import SWRENDER
from tests.server.test_datasets_route import raw_upload

pytestmark = pytest.mark.e2e

GRADED_TF = {"domain": "normalized", "opacity": [[0, 0], [0.3, 0], [0.35, 0.5], [1, 0.9]],
             "color": [[0, 1, 0.7, 0.5], [1, 1, 1, 1]], "gradient_opacity": [[0, 0], [0.1, 0], [0.3, 1], [1, 1]],
             "shading": {"enabled": True}}
CASES = {
    "composite, crop, two planes, gradient opacity": dict(
        blend="composite", tf=GRADED_TF, crop=[0.1, 0, 0.2, 0.8, 0.9, 1],
        clip=[[0.6, -0.3, 0.2, 5], [0, 0, -1, 30]]),
    "mip, crop": dict(blend="mip", tf="ct-bone", crop=[0, 0.2, 0, 0.6, 1, 1], clip=[]),
    "average, clip": dict(blend="average", tf="ct-skin", crop=None, clip=[[1, 0.5, 0, -10]]),
}


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))


@pytest.mark.parametrize("case", CASES)
def test_swrender_flags_render_what_the_service_renders(service, tmp_path, case):
    c = CASES[case]
    w, h = 96, 80
    tf_arg = c["tf"]
    if isinstance(tf_arg, dict):
        tf_arg = str(tmp_path / "tf.json")
        (tmp_path / "tf.json").write_text(json.dumps(c["tf"]))
    cmd = [str(SWRENDER), str(DATA / "cthead.json"), "--azimuth", "35", "--elevation", "15", "--size", f"{w}x{h}",
           "--tf", tf_arg, "--blend", c["blend"], "--ert", "1", "--out", str(tmp_path / "cli.png")]
    if c["crop"]:
        cmd += ["--crop", ",".join(map(str, c["crop"]))]
    for p in c["clip"]:
        cmd += ["--clip", ",".join(map(str, p))]
    subprocess.run(cmd, check=True, capture_output=True)
    cli = pixels((tmp_path / "cli.png").read_bytes())

    body = {"dataset": "cthead", "view": {"azimuth": 35, "elevation": 15}, "width": w, "height": h,
            "transfer_function": c["tf"], "blend": c["blend"], "method": "1d", "quality": {"ert": 1.0},
            "format": "png"}
    if c["crop"]:
        body["crop"] = {"min": c["crop"][:3], "max": c["crop"][3:]}
    if c["clip"]:
        body["clip_planes"] = [{"normal": p[:3], "offset": p[3]} for p in c["clip"]]
    with service.http() as http:
        r = http.post("/render", json=body)
        plain = http.post("/render", json={k: v for k, v in body.items() if k not in ("crop", "clip_planes")})
    assert r.status_code == 200 and plain.status_code == 200, r.text
    got = pixels(r.content)
    assert got.shape == cli.shape
    assert np.array_equal(got, cli), f"{np.count_nonzero(np.any(got != cli, axis=2))} pixels differ"
    assert got[..., :3].max() > 0, "an empty frame proves nothing"
    assert not np.array_equal(got, pixels(plain.content)), "the crop / clip must change the image"


def test_swrender_rejects_a_bad_crop_and_a_seventh_plane(tmp_path):
    base = [str(SWRENDER), str(DATA / "cthead.json"), "--size", "16x16", "--out", str(tmp_path / "x.png")]
    bad = subprocess.run(base + ["--crop", "0,0,0,1.5,1,1"], capture_output=True, text=True)
    assert bad.returncode != 0 and "crop" in bad.stderr, bad.stderr
    seven = subprocess.run(base + sum((["--clip", f"1,0,0,{i}"] for i in range(7)), []), capture_output=True, text=True)
    assert seven.returncode != 0 and "clip" in seven.stderr, seven.stderr
    assert not (tmp_path / "x.png").exists()


def test_the_issues_spike_on_float_data_renders_the_voxels_that_carry_it(service):
    """[[30007, 0], [30008, 1], [30009, 0]] on float32 data with fractional values over a wide range."""
    rng = np.random.default_rng(12)
    vol = rng.uniform(-0.5, 65535.5, (32, 24, 16)).astype(np.float32)  # every voxel a distinct value
    vol[(vol > 30006) & (vol < 30010)] = 0                               # none near the spike but the cubes'
    vol[4:12, 6:18, 3:13] = 30008.0
    vol[20:28, 6:18, 3:13] = 30007.0
    spike = {"domain": "absolute", "opacity": [[30007, 0], [30008, 1], [30009, 0]], "color": [[0, 1]]}
    with service.http() as c:
        r = c.post("/datasets", files=raw_upload(vol, spacing=[1, 1, 1]), data={"name": "spike32"})
        assert r.status_code in (201, 409), r.text
        name = r.json()["dataset"]["name"] if r.status_code == 201 else "spike32"
        r = c.post("/render", json={"dataset": name, "view": {"azimuth": 0, "elevation": 0}, "width": 64, "height": 48,
                                    "transfer_function": spike, "method": "1d", "format": "float", "background": None})
        assert r.status_code == 200, r.text
    alpha = np.frombuffer(r.content, np.float32).reshape(48, 64, 4)[..., 3]
    cols = np.nonzero(alpha.sum(axis=0) > 0.5)[0]
    assert alpha.max() == pytest.approx(1.0, abs=1e-6), "the 30008 cube shows, fully opaque"
    assert 6 <= cols.size <= 24 and cols.max() - cols.min() < 24, "and the 30007 cube stays empty"


def test_swrender_classification_post(tmp_path):
    """--classification post resamples values and classifies each sample: another image than pre on cthead's
    bone; it falls back to pre where it does not apply (mip), and is refused with --method (serial only)."""
    def run(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run([str(SWRENDER), str(DATA / "cthead.json"), "--azimuth", "35", "--elevation", "15",
                               "--size", "96x80", "--tf", "ct-bone", "--slice-samples", "2", *extra],
                              capture_output=True, text=True)

    def image(name: str, *extra: str) -> np.ndarray:
        out = tmp_path / f"{name}.png"
        assert run("--out", str(out), *extra).returncode == 0
        return pixels(out.read_bytes())

    pre, post = image("pre"), image("post", "--classification", "post")
    assert pre[..., 3].any() and post[..., 3].any()
    changed = np.abs(pre.astype(int) - post.astype(int)).max(axis=2) > 2
    assert changed.mean() > 0.01, "post-classification left the image as pre-classification renders it"
    assert np.array_equal(image("mip", "--blend", "mip"), image("mip_post", "--blend", "mip", "--classification", "post"))
    refused = run("--out", str(tmp_path / "x.png"), "--classification", "post", "--method", "1d")
    assert refused.returncode == 2 and "serial only" in refused.stderr
