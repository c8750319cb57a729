# test_classification_options_e2e.py: crop box, clip planes, gradient opacity and narrow TF features
# (issue 12) through the real service and pool.
from __future__ import annotations

import numpy as np
import pytest

from tests.server.test_datasets_route import raw_upload

pytestmark = pytest.mark.e2e

W, H = 96, 80
FRONT = {"azimuth": 0, "elevation": 0}  # looking along z: image columns follow x, rows y


def render(c, **fields) -> np.ndarray:
    body = {"dataset": "cthead", "view": FRONT, "width": W, "height": H, "transfer_function": "ct-bone",
            "method": "1d", "format": "float", "background": None, **fields}
    r = c.post("/render", json=body)
    assert r.status_code == 200, r.text
    return np.frombuffer(r.content, np.float32).reshape(body["height"], body["width"], 4)


def test_crop_left_half_and_the_same_clip_plane(service):
    with service.http() as c:
        whole = render(c)
        left = render(c, crop={"min": [0, 0, 0], "max": [0.5, 1, 1]})
        clipped = render(c, clip_planes=[{"normal": [1, 0, 0], "offset": 0}])  # x > centre removed
    assert np.array_equal(left, clipped), "the crop and the plane remove the same voxels"
    # One side of the image's centre column is empty, the other equals the uncropped render
    # away from the cut (rays along z stay in their column of voxels).
    cols = np.nonzero(left[..., 3].sum(axis=0))[0]
    assert cols.size > 10
    kept_right = cols.mean() > W / 2
    far_kept = slice(W // 2 + 2, W) if kept_right else slice(0, W // 2 - 2)
    far_gone = slice(0, W // 2 - 2) if kept_right else slice(W // 2 + 2, W)
    assert not left[:, far_gone].any(), "the cropped half must be empty"
    assert whole[:, far_gone, 3].sum() > 10, "and it was not empty before"
    assert np.array_equal(left[:, far_kept], whole[:, far_kept])


def test_gradient_opacity_of_factor_one_changes_nothing(service):
    tf = {"domain": "normalized", "opacity": [[0, 0], [0.3, 0], [0.35, 0.6], [1, 0.6]],
          "color": [[0, 1, 0.8, 0.6], [1, 1, 1, 1]], "shading": {"enabled": True}}
    with service.http() as c:
        plain = render(c, transfer_function=tf)
        graded = render(c, transfer_function={**tf, "gradient_opacity": [[0, 1], [0.5, 1], [1, 1]]})
        cut = render(c, transfer_function={**tf, "gradient_opacity": [[0, 0], [0.2, 0], [0.2, 1], [1, 1]]})
    assert plain[..., 3].sum() > 100
    assert np.array_equal(plain, graded)
    assert cut[..., 3].sum() < plain[..., 3].sum(), "factor 0 below 0.2 of the largest gradient removes voxels"


def test_spike_on_full_range_u16_data_renders_the_voxels_that_carry_it(service):
    vol = np.zeros((32, 24, 16), np.uint16)
    vol[0, 0, 0] = 65535                      # the value range spans the type: 65536 values
    vol[4:12, 6:18, 3:13] = 30008             # the spike's value
    vol[20:28, 6:18, 3:13] = 30007            # its neighbour
    with service.http() as c:
        r = c.post("/datasets", files=raw_upload(vol), data={"name": "spike16"})
        assert r.status_code == 201, r.text
        name = r.json()["dataset"]["name"]
        spike = {"domain": "absolute", "opacity": [[30007, 0], [30008, 1], [30009, 0]], "color": [[0, 1]]}
        img = render(c, dataset=name, transfer_function=spike, width=64, height=48)
    alpha = img[..., 3]
    cols = np.nonzero(alpha.sum(axis=0) > 0.5)[0]
    assert alpha.max() == 1.0 and 6 <= cols.size <= 24, "the 30008 cube shows, fully opaque"
    # The 30007 cube (the other third of the x range) stays empty.
    assert cols.max() - cols.min() < 24


@pytest.mark.parametrize("fields,field,text", [
    ({"crop": {"min": [0, 1.5, 0], "max": [1, 1, 1]}}, "crop.min[1]", "1.5"),
    ({"crop": {"min": [0.6, 0, 0], "max": [0.4, 1, 1]}}, "crop.max", "crop.min"),
    ({"clip_planes": [{"normal": [1, 0, 0], "offset": i} for i in range(7)]}, "clip_planes", "at most 6"),
    ({"clip_planes": [{"normal": [0, 0, 0], "offset": 1}]}, "clip_planes[0].normal", "must not be zero"),
    ({"transfer_function": {"opacity": [[0, 1]], "gradient_opacity": [[0, 2]]}}, "transfer_function", "factor"),
])
def test_bad_crop_clip_and_gradient_opacity_are_422_naming_the_field(service, fields, field, text):
    with service.http() as c:
        r = c.post("/render", json={"dataset": "cthead", "width": 32, "height": 32, **fields})
        assert r.status_code == 422, r.text
        err = r.json()["error"]
        assert err["field"] == field and text in err["message"], err
        assert c.get("/health").status_code == 200
