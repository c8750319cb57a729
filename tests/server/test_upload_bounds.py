# test_upload_bounds.py: a header's declared size is checked against the limits and the bytes received before
# anything is allocated, and compressed data is inflated with a byte limit (uploads.py).
from __future__ import annotations

import gzip
import io
import json
import tracemalloc

import nibabel as nib
import numpy as np
import pytest

from app.uploads import UploadError, inflate_bounded

MB = 1 << 20


def nifti_header_bytes(shape, dtype, data: bytes = b"") -> bytes:
    hdr = nib.Nifti1Header()
    hdr.set_data_shape(shape)
    hdr.set_data_dtype(dtype)
    hdr["vox_offset"] = 352
    return hdr.binaryblock + b"\0" * 4 + data  # 348-byte header, 4-byte extension flag, voxels


def peak_mb_of(fn):
    tracemalloc.start()
    try:
        result = fn()
        return result, tracemalloc.get_traced_memory()[1] / MB
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("max_upload", [None, 8 << 30])
def test_tiny_nifti_claiming_4_gib_is_refused_without_allocating(make_client, fake_pool, max_upload):
    """The issue's case: 368 bytes whose header claims 1024x1024x512 float64 (4 GiB)."""
    body = nifti_header_bytes((1024, 1024, 512), np.float64, b"\0" * 16)
    assert len(body) == 368
    client = make_client(fake_pool, **({"max_upload_bytes": max_upload} if max_upload else {}))
    r, peak = peak_mb_of(lambda: client.post("/datasets", files={"file": ("big.nii", body)}))
    error = r.json()["error"]
    assert error["field"] == "file" and peak < 64, (r.status_code, peak)
    if max_upload is None:  # over the 512 MiB default
        assert r.status_code == 413 and "settings.max_upload_bytes" in error["message"]
        assert str(1024 * 1024 * 512 * 8) in error["message"]
    else:  # within the limit, but the bytes are not there
        assert r.status_code == 422 and "truncated" in error["message"] and "4294967296" in error["message"]
    assert "big" not in [d["name"] for d in client.get("/datasets").json()["datasets"]]


def test_gzip_nifti_bomb_stops_at_the_declared_size(client):
    """A .nii.gz whose header declares 64^3 uint8 but whose stream inflates to 64 MiB."""
    raw = nifti_header_bytes((64, 64, 64), np.uint8, bytes(64 * MB))
    body = gzip.compress(raw, 9)
    assert len(body) < MB
    r, peak = peak_mb_of(lambda: client.post("/datasets", files={"file": ("bomb.nii.gz", body)}))
    assert r.status_code == 422 and r.json()["error"]["field"] == "file", r.text
    assert "inflates to more than" in r.json()["error"]["message"] and peak < 48


def test_gzip_nifti_within_its_declared_size_is_stored(client, tmp_path):
    vol = np.arange(4 * 5 * 6, dtype=np.uint8).reshape(4, 5, 6)
    body = gzip.compress(nifti_header_bytes(vol.shape, np.uint8, vol.tobytes(order="F")))
    r = client.post("/datasets", files={"file": ("ok.nii.gz", body)})
    assert r.status_code == 201, r.text
    assert r.json()["dataset"]["dims"] == [4, 5, 6]


def nrrd_bytes(sizes, kind="uint8", encoding="raw", data=b"") -> bytes:
    head = (f"NRRD0004\ntype: {kind}\ndimension: 3\nsizes: {' '.join(map(str, sizes))}\n"
            f"encoding: {encoding}\nendian: little\n\n").encode()
    return head + data


def test_gzip_nrrd_declaring_more_than_the_limit_is_refused_before_inflating(make_client, fake_pool):
    client = make_client(fake_pool, max_upload_bytes=4 * MB)
    body = nrrd_bytes((1024, 1024, 1024), encoding="gzip", data=gzip.compress(bytes(8 * MB)))
    r = client.post("/datasets", files={"file": ("big.nrrd", body)})
    assert r.status_code == 413 and r.json()["error"]["field"] == "file"
    assert "settings.max_upload_bytes" in r.json()["error"]["message"]


def test_gzip_nrrd_bomb_stops_at_the_declared_size(client):
    body = nrrd_bytes((16, 16, 16), encoding="gzip", data=gzip.compress(bytes(64 * MB), 9))
    r, peak = peak_mb_of(lambda: client.post("/datasets", files={"file": ("bomb.nrrd", body)}))
    assert r.status_code == 422 and "inflates to more than the 4096 bytes" in r.json()["error"]["message"], r.text
    assert peak < 48


def test_nrrd_sizes_against_the_bytes_received(client, tmp_path):
    r = client.post("/datasets", files={"file": ("short.nrrd", nrrd_bytes((64, 64, 64), data=bytes(100)))})
    assert r.status_code == 422 and "truncated" in r.json()["error"]["message"]
    r = client.post("/datasets", files={"file": ("shortgz.nrrd", nrrd_bytes((64, 64, 64), encoding="gzip",
                                                                            data=gzip.compress(bytes(100))))})
    assert r.status_code == 422 and "truncated" in r.json()["error"]["message"]
    vol = np.arange(4 * 5 * 6, dtype=np.uint16)
    ok = nrrd_bytes((4, 5, 6), kind="uint16", encoding="gzip", data=gzip.compress(vol.tobytes()))
    r = client.post("/datasets", files={"file": ("fine.nrrd", ok)})
    assert r.status_code == 201, r.text
    assert r.json()["dataset"]["dims"] == [4, 5, 6]


def test_raw_sidecar_declaring_more_than_the_limit(make_client, fake_pool):
    client = make_client(fake_pool, max_upload_bytes=4 * MB)
    sidecar = {"dims": [512, 512, 512], "dtype": "float32", "compression": "gzip"}
    files = {"file": ("v.raw", gzip.compress(bytes(MB))), "sidecar": ("v.json", json.dumps(sidecar).encode())}
    r = client.post("/datasets", files=files)
    assert r.status_code == 413 and r.json()["error"]["field"] == "sidecar.dims"
    assert "settings.max_upload_bytes" in r.json()["error"]["message"]


def test_inflate_bounded():
    out = io.BytesIO()
    assert inflate_bounded(io.BytesIO(gzip.compress(b"x" * 1000)), out, 1000) == 1000 and out.getvalue() == b"x" * 1000
    with pytest.raises(UploadError, match="more than the 999 bytes"):
        inflate_bounded(io.BytesIO(gzip.compress(b"x" * 1000)), io.BytesIO(), 999)
    with pytest.raises(UploadError, match="truncated"):
        inflate_bounded(io.BytesIO(gzip.compress(b"x" * 1000)[:-12]), io.BytesIO(), 1000)
    import bz2
    assert inflate_bounded(io.BytesIO(bz2.compress(b"y" * 5000)), io.BytesIO(), 5000, gz=False) == 5000
    with pytest.raises(UploadError, match="more than"):
        inflate_bounded(io.BytesIO(bz2.compress(bytes(10 * MB))), io.BytesIO(), MB, gz=False)
