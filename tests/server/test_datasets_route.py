# test_datasets_route.py: GET /datasets, uploads (raw + JSON, NRRD, NIfTI), their limits, and loads.
from __future__ import annotations

import gzip
import json
import os
import tempfile

import nibabel as nib
import nrrd
import numpy as np
import pytest

from tests.conftest import DATA


def volume(dtype=np.uint16, shape_xyz=(8, 6, 4)) -> np.ndarray:
    """A small volume indexed [x, y, z] whose values tell the voxel: 100 z + 10 y + x."""
    x, y, z = np.meshgrid(*[np.arange(n) for n in shape_xyz], indexing="ij")
    return (100 * z + 10 * y + x).astype(dtype)


def stored_array(folder, name) -> tuple[dict, np.ndarray]:
    """The stored sidecar and its voxels indexed [x, y, z]."""
    meta = json.loads((folder / f"{name}.json").read_text())
    raw = (folder / meta["file"]).read_bytes()
    if meta.get("compression") == "gzip":
        raw = gzip.decompress(raw)
    x, y, z = meta["dims"]
    order = "<" if meta["endianness"] == "little" else ">"
    vol = np.frombuffer(raw, np.dtype(meta["dtype"]).newbyteorder(order)).reshape(z, y, x)
    return meta, vol.transpose(2, 1, 0)


def raw_upload(vol: np.ndarray, **sidecar):
    meta = {"file": "../../../etc/passwd", "dims": list(vol.shape), "dtype": vol.dtype.name, "endianness": "little",
            "spacing": [1, 1, 2]}
    meta.update(sidecar)
    data = vol.tobytes(order="F")
    if meta.get("compression") == "gzip":
        data = gzip.compress(data)
    return {"file": ("scan.raw", data, "application/octet-stream"),
            "sidecar": ("scan.json", json.dumps(meta).encode(), "application/json")}


def test_lists_the_bundled_dataset(client):
    r = client.get("/datasets")
    assert r.status_code == 200
    sets = {d["name"]: d for d in r.json()["datasets"]}
    assert sets["cthead"]["dims"] == [256, 256, 113]
    assert sets["cthead"]["dtype"] == "uint16" and sets["cthead"]["origin"] == "bundled"


def test_upload_raw_and_sidecar(client, tmp_path):
    vol = volume()
    r = client.post("/datasets", files=raw_upload(vol), data={"name": "phantom"})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["dataset"]["name"] == "phantom" and body["converted_from"] == "raw"
    assert body["dataset"]["origin"] == "uploaded" and body["dataset"]["dims"] == [8, 6, 4]
    folder = tmp_path / "uploads"
    meta, stored = stored_array(folder, "phantom")
    assert meta["file"] == "phantom.u16.raw"                 # the server's name, not the client's
    assert np.array_equal(stored, vol)
    assert meta["value_range"] == [0, 357] and meta["spacing"] == [1, 1, 2]
    assert sorted(p.name for p in folder.iterdir()) == ["phantom.json", "phantom.u16.raw"]
    names = [d["name"] for d in client.get("/datasets").json()["datasets"]]
    assert "phantom" in names
    assert client.get(f"/progress/{body['progress_id']}").json()["state"] == "done"


def test_upload_gzip_raw_big_endian(client, tmp_path):
    vol = volume(np.int16)
    files = raw_upload(vol.astype(">i2"), compression="gzip", endianness="big", dtype="int16")
    r = client.post("/datasets", files=files, data={"name": "be"})
    assert r.status_code == 201, r.text
    meta, stored = stored_array(tmp_path / "uploads", "be")
    assert meta["file"] == "be.i16.raw.gz" and np.array_equal(stored, vol)


def test_upload_nrrd(client, tmp_path):
    vol = volume(np.uint8)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "x.nrrd")
        nrrd.write(path, vol, {"spacings": [0.5, 0.5, 1.5], "encoding": "gzip"}, index_order="F")
        data = open(path, "rb").read()
    r = client.post("/datasets", files={"file": ("knee.nrrd", data)})
    assert r.status_code == 201, r.text
    assert r.json()["dataset"]["name"] == "knee" and r.json()["converted_from"] == "nrrd"
    meta, stored = stored_array(tmp_path / "uploads", "knee")
    assert np.array_equal(stored, vol) and meta["spacing"] == [0.5, 0.5, 1.5]


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
def test_upload_nifti(client, tmp_path, suffix):
    vol = volume(np.int16)
    img = nib.Nifti1Image(vol, np.diag([0.9, 0.9, 2.5, 1.0]))
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "brain" + suffix)
        nib.save(img, path)
        data = open(path, "rb").read()
    r = client.post("/datasets", files={"file": ("brain" + suffix, data)})
    assert r.status_code == 201, r.text
    assert r.json()["converted_from"] == "nifti"
    meta, stored = stored_array(tmp_path / "uploads", "brain")
    assert np.array_equal(stored, vol)
    assert meta["dtype"] == "int16" and np.allclose(meta["spacing"], [0.9, 0.9, 2.5])


def test_nifti_float64_becomes_float32(client, tmp_path):
    vol = volume(np.float64) / 7.0
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "f.nii")
        nib.save(nib.Nifti1Image(vol, np.eye(4)), path)
        data = open(path, "rb").read()
    r = client.post("/datasets", files={"file": ("f.nii", data)}, data={"name": "f64"})
    assert r.status_code == 201, r.text
    meta, stored = stored_array(tmp_path / "uploads", "f64")
    assert meta["dtype"] == "float32" and "float64" in meta["derived"]
    assert np.allclose(stored, vol.astype(np.float32))


def test_name_collision_gets_a_server_name(client):
    r = client.post("/datasets", files=raw_upload(volume()), data={"name": "cthead"})
    assert r.status_code == 201
    assert r.json()["dataset"]["name"] == "cthead-2"
    r = client.post("/datasets", files=raw_upload(volume()), data={"name": "cthead"})
    assert r.json()["dataset"]["name"] == "cthead-3"


@pytest.mark.parametrize("name", ["../evil", "a/b", "..", "sub\\dir", "/etc/passwd"])
def test_a_path_in_the_name_is_rejected(client, tmp_path, name):
    r = client.post("/datasets", files=raw_upload(volume()), data={"name": name})
    assert r.status_code == 422
    assert r.json()["error"]["field"] == "name"
    assert not list(tmp_path.rglob("*.json"))  # nothing stored, anywhere


def test_a_path_in_the_file_name_is_rejected(client):
    files = raw_upload(volume())
    files["file"] = ("../../etc/scan.raw", files["file"][1])
    r = client.post("/datasets", files=files)
    assert r.status_code == 422
    assert r.json()["error"]["field"] == "file"


def test_name_with_bad_characters(client):
    r = client.post("/datasets", files=raw_upload(volume()), data={"name": "my scan!"})
    assert r.status_code == 422 and r.json()["error"]["field"] == "name"


def test_oversize_upload_is_413_and_the_service_keeps_serving(make_client, fake_pool, tmp_path):
    client = make_client(fake_pool, max_upload_bytes=2000)
    big = raw_upload(volume(np.uint16, (16, 16, 8)))
    r = client.post("/datasets", files=big)
    assert r.status_code == 413
    err = r.json()["error"]
    assert err["field"] == "file" and "2000" in err["message"]
    assert client.post("/datasets", files=raw_upload(volume(np.uint8, (4, 4, 4)))).status_code == 201
    assert client.post("/render", json={"dataset": "cthead", "width": 8, "height": 8}).status_code == 200


def test_oversize_upload_without_content_length(make_client, fake_pool):
    """A chunked body has no Content-Length: the limit cuts it off while it streams in."""
    client = make_client(fake_pool, max_upload_bytes=5000)
    boundary = "XyZ"
    payload = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"a.raw\"\r\n\r\n").encode() \
        + b"\0" * 20000 + f"\r\n--{boundary}--\r\n".encode()

    def chunks():
        for i in range(0, len(payload), 1000):
            yield payload[i:i + 1000]

    r = client.post("/datasets", content=chunks(), headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
    assert r.status_code == 413
    assert r.json()["error"]["field"] == "file"


def test_too_many_voxels(make_client, fake_pool):
    client = make_client(fake_pool, max_voxels=100)
    r = client.post("/datasets", files=raw_upload(volume()))
    assert r.status_code == 413 and r.json()["error"]["field"] == "sidecar.dims"


@pytest.mark.parametrize("change,field", [
    ({"dims": [8, 6]}, "sidecar.dims"),
    ({"dims": [8, 6, 0]}, "sidecar.dims"),
    ({"dims": [8, 6, 5]}, "file"),             # more voxels than the payload has: truncated
    ({"dims": [8, 6, 3]}, "file"),             # fewer: the payload is too large
    ({"dtype": "complex64"}, "sidecar.dtype"),
    ({"endianness": "middle"}, "sidecar.endianness"),
    ({"spacing": [1, 0, 1]}, "sidecar.spacing"),
    ({"compression": "bzip2"}, "sidecar.compression"),
])
def test_bad_sidecars_name_the_field(client, change, field):
    r = client.post("/datasets", files=raw_upload(volume(), **change))
    assert r.status_code == 422, r.text
    assert r.json()["error"]["field"] == field


def test_raw_without_sidecar(client):
    r = client.post("/datasets", files={"file": ("a.raw", b"\0" * 64)})
    assert r.status_code == 422 and r.json()["error"]["field"] == "sidecar"


def test_missing_file_field(client):
    r = client.post("/datasets", data={"name": "x"}, files={"sidecar": ("s.json", b"{}")})
    assert r.status_code == 422 and r.json()["error"]["field"] == "file"


def test_broken_nifti_and_nrrd(client):
    nifti_like = bytearray(400)
    nifti_like[0:4] = (348).to_bytes(4, "little")
    nifti_like[344:348] = b"n+1\0"
    r = client.post("/datasets", files={"file": ("x.nii", bytes(nifti_like))})
    assert r.status_code == 422 and r.json()["error"]["field"] == "file"
    r = client.post("/datasets", files={"file": ("x.nrrd", b"NRRD0004\ntype: float\ndimension: 2\nsizes: 2 2\n\n")})
    assert r.status_code == 422 and r.json()["error"]["field"] == "file"


def test_upload_progress_under_a_client_id(client):
    r = client.post("/datasets", files=raw_upload(volume()), headers={"X-Progress-Id": "myupload123"})
    assert r.status_code == 201 and r.json()["progress_id"] == "myupload123"
    p = client.get("/progress/myupload123").json()
    assert p["kind"] == "upload" and p["state"] == "done" and p["fraction"] == 1.0


def test_upload_starts_a_load_when_the_pool_is_up(client, fake_pool):
    r = client.post("/datasets", files=raw_upload(volume()), data={"name": "vol"})
    load_id = r.json()["load_progress_id"]
    assert load_id
    for _ in range(50):
        if client.get(f"/progress/{load_id}").json()["state"] == "done":
            break
    assert client.get(f"/progress/{load_id}").json()["state"] == "done"
    assert any(h["type"] == "load" and h["dataset"] == "vol" for h in fake_pool.requests)


def test_load_endpoint(client, fake_pool):
    r = client.post("/datasets/cthead/load")
    assert r.status_code == 202
    pid = r.json()["progress_id"]
    state = None
    for _ in range(50):
        state = client.get(f"/progress/{pid}").json()["state"]
        if state != "running":
            break
    assert state == "done"
    assert client.post("/datasets/nope/load").status_code == 404
    resident = {d["name"]: d["resident"] for d in client.get("/datasets").json()["datasets"]}
    assert resident["cthead"] is True


def test_unknown_progress_id(client):
    r = client.get("/progress/doesnotexist")
    assert r.status_code == 404 and r.json()["error"]["field"] == "task_id"


def test_bundled_data_is_untouched(client):
    before = sorted(p.name for p in DATA.iterdir())
    client.post("/datasets", files=raw_upload(volume()), data={"name": "zz"})
    assert sorted(p.name for p in DATA.iterdir()) == before
