# test_schema_limits.py: issue 10 items 8-10 against the server with an injected pool: upload names follow the
# pool's rule (one rule, from proto/schema/request.json), an all-NaN upload is refused at upload, JSON nested
# past the schema's x-max-depth is a 4xx naming the field and the limit on every way in (render body, sidecar,
# WebSocket message, a sidecar in a data folder), view.zoom 1e-170 is a 422 naming the field and the range.
from __future__ import annotations

import json
import os
import tempfile

import nrrd
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app import json_depth
from app.request_schema import DATASET_NAME_MAX, MAX_DEPTH, SCHEMA, dataset_name_error
from tests.conftest import DATA
from tests.server.test_datasets_route import raw_upload, volume
from tests.server.test_ws import next_frame, view

DEEP = 100_000  # levels: far past Python's recursion limit
RENDER = {"dataset": "cthead", "width": 16, "height": 16}


def deep_list(levels: int) -> str:
    return "[" * levels + "]" * levels


def names(client) -> list[str]:
    return [d["name"] for d in client.get("/datasets").json()["datasets"]]


# --- Item 8: upload names by the pool's rule
@pytest.mark.parametrize("name", ["a..b", "cthead\n", "scan.", "-scan", "n" * (DATASET_NAME_MAX + 1), "caf\u00e9"])
def test_upload_names_the_pool_refuses_are_refused(client, tmp_path, name):
    assert dataset_name_error(name) is not None
    r = client.post("/datasets", files=raw_upload(volume()), data={"name": name})
    assert r.status_code == 422, r.text
    error = r.json()["error"]
    assert error["field"] == "name" and "data set name" in error["message"]
    assert not list((tmp_path / "uploads").glob("*.json"))
    assert name not in names(client)


def test_a_derived_name_follows_the_rule(client):
    """A file name the rule would refuse ('my..scan..raw') gives a name it accepts, which the catalogue lists."""
    files = raw_upload(volume())
    files["file"] = ("My..Scan...raw", files["file"][1])
    r = client.post("/datasets", files=files)
    assert r.status_code == 201, r.text
    name = r.json()["dataset"]["name"]
    assert name == "my.scan" and dataset_name_error(name) is None and name in names(client)


def test_the_catalogue_lists_no_name_the_pool_refuses(make_client, fake_pool, tmp_path):
    folder = tmp_path / "data"
    folder.mkdir()
    meta = json.loads((DATA / "cthead.json").read_text())
    meta["file"] = str(DATA / meta["file"])
    for stem in ("ok.name", "bad..name"):
        (folder / f"{stem}.json").write_text(json.dumps(meta))
    (folder / "deep.json").write_text('{"file": "x", "dims": [1, 1, 1], "dtype": "uint8", "x": ' + deep_list(DEEP) + "}")
    client = make_client(fake_pool, data_dirs=[folder])
    r = client.get("/datasets")
    assert r.status_code == 200
    listed = names(client)
    assert "ok.name" in listed and "bad..name" not in listed and "deep" not in listed


# --- Item 8: an all-NaN (all non-finite) upload
@pytest.mark.parametrize("fill", [np.nan, np.inf, "mixed"])
def test_an_upload_without_a_finite_value_is_refused(client, tmp_path, fill):
    vol = np.full((8, 6, 4), np.nan if fill == "mixed" else fill, np.float32)
    if fill == "mixed":
        vol[::2] = -np.inf
    r = client.post("/datasets", files=raw_upload(vol), data={"name": "nan"})
    assert r.status_code == 422, r.text
    assert r.json()["error"]["field"] == "file" and "no finite value" in r.json()["error"]["message"]
    assert not list((tmp_path / "uploads").glob("nan*")) and "nan" not in names(client)


def test_an_all_nan_nrrd_is_refused_and_one_finite_voxel_is_enough(client):
    vol = np.full((4, 4, 4), np.nan, np.float32)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "x.nrrd")
        nrrd.write(path, vol, index_order="F")
        r = client.post("/datasets", files={"file": ("allnan.nrrd", open(path, "rb").read())})
        assert r.status_code == 422 and "no finite value" in r.json()["error"]["message"], r.text
        vol[1, 2, 3] = 7.0
        nrrd.write(path, vol, index_order="F")
        r = client.post("/datasets", files={"file": ("onevoxel.nrrd", open(path, "rb").read())})
    assert r.status_code == 201, r.text
    assert r.json()["dataset"]["value_range"] == [7.0, 7.0]


# --- Item 9: nesting
def test_a_sidecar_nested_100000_levels_is_a_4xx_naming_the_limit(client):
    files = raw_upload(volume())
    files["sidecar"] = ("scan.json", ('{"dims": [8, 6, 4], "dtype": "uint16", "description": ' + deep_list(DEEP) +
                                      "}").encode(), "application/json")
    r = client.post("/datasets", files=files, data={"name": "deep"})
    assert r.status_code == 422, r.text
    error = r.json()["error"]
    assert error["field"] == "sidecar.description" and f"deeper than {MAX_DEPTH}" in error["message"]
    assert "deep" not in names(client)


@pytest.mark.parametrize("levels", [MAX_DEPTH, DEEP])  # the top object is level 1: MAX_DEPTH + 1 in all
def test_a_render_body_nested_too_deep_is_a_422(client, fake_pool, levels):
    body = '{"dataset": "cthead", "transfer_function": ' + deep_list(levels) + "}"
    r = client.post("/render", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    error = r.json()["error"]
    assert error["field"] == "transfer_function" and f"deeper than {MAX_DEPTH} levels" in error["message"]
    assert fake_pool.requests == []
    assert client.post("/render", json=RENDER).status_code == 200


def test_nesting_at_the_limit_is_not_refused_for_its_depth(client):
    body = '{"dataset": "cthead", "transfer_function": ' + deep_list(MAX_DEPTH - 1) + "}"
    r = client.post("/render", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422 and "deeper" not in r.text  # refused as a bad TF, not as too deep


def test_a_deep_websocket_message_gets_an_error_and_the_connection_stays(client):
    """The message fits ws_max_message_bytes (64 KiB) yet nests 30000 levels: past Python's recursion limit."""
    with client.websocket_connect("/ws") as ws:
        ws.send_text('{"type": "view", "view": ' + "[" * 30000 + "]" * 30000 + "}")
        error = json.loads(ws.receive_text())
        assert error["type"] == "error" and error["status"] == 422
        assert error["error"]["field"] == "view" and f"deeper than {MAX_DEPTH}" in error["error"]["message"]
        ws.send_text(view(33))
        header, image = next_frame(ws)
        while header["view"]["azimuth"] != 33:
            header, image = next_frame(ws)
        assert image[:4] == b"\x89PNG"


# --- Item 10: zoom
@pytest.mark.parametrize("zoom", [1e-170, 1e170, 0.0, -1.0])
def test_zoom_out_of_range_is_a_422_naming_the_field_and_range(client, fake_pool, zoom):
    r = client.post("/render", json={**RENDER, "view": {"zoom": zoom}})
    assert r.status_code == 422, r.text
    error = r.json()["error"]
    z = SCHEMA["properties"]["view"]["properties"]["zoom"]
    assert error["field"] == "view.zoom" and f"[{z['minimum']:g}, {z['maximum']:g}]" in error["message"]
    assert fake_pool.requests == []



# --- The nesting check itself, against the depth of what json.loads builds
json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.text(alphabet='[]{}"\\:,ab\u00e9 ', max_size=8),
                           lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(alphabet='[]{}"\\:ab ', max_size=4), inner, max_size=3),
                           max_leaves=60)


def _depth(value) -> int:
    children = value.values() if isinstance(value, dict) else value if isinstance(value, list) else None
    return 0 if children is None else 1 + max(map(_depth, children), default=0)


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.dictionaries(st.text(alphabet='ab"\\[{', min_size=1, max_size=4), json_values, min_size=1, max_size=3),
       st.integers(1, 6))
def test_the_nesting_check_agrees_with_json_loads(document, limit):
    """Brackets inside strings and escaped quotes do not count; the field named is the top-level key over the limit."""
    text = json.dumps(document, ensure_ascii=False)
    deep = [k for k, v in document.items() if 1 + _depth(v) > limit]
    try:
        json_depth.check_depth(text, limit)
    except json_depth.JsonTooDeep as e:
        assert deep and e.field == deep[0], (text, limit)
    else:
        assert not deep, (text, limit)
