# test_histogram.py: GET /datasets/{name}/histogram on the bundled CThead (gzip) and on phantoms written
# here (memory-mapped raw u16, raw and gzip float32 with NaNs, gzip NRRD int16): exact counts against numpy,
# the bins limit, caching per data set file, and broken files.
from __future__ import annotations

import gzip
import json
import os

import nrrd
import numpy as np
import pytest

from app.histogram import MAX_BINS, histograms
from tests.conftest import DATA


def write_raw(folder, name: str, vol_zyx: np.ndarray, compress: bool = False) -> None:
    """NAME.json + NAME.<dtype>.raw[.gz] as the shared data README describes (x fastest)."""
    folder.mkdir(parents=True, exist_ok=True)
    data = vol_zyx.astype(vol_zyx.dtype.newbyteorder("<")).tobytes()
    file = f"{name}.raw" + (".gz" if compress else "")
    (folder / file).write_bytes(gzip.compress(data) if compress else data)
    z, y, x = vol_zyx.shape
    (folder / f"{name}.json").write_text(json.dumps({
        "file": file, "dims": [x, y, z], "dtype": vol_zyx.dtype.name, "endianness": "little",
        "compression": "gzip" if compress else "none"}))


@pytest.fixture
def data_dir(tmp_path):
    return tmp_path / "data"


@pytest.fixture
def hclient(make_client, fake_pool, data_dir):
    data_dir.mkdir()
    return make_client(fake_pool, data_dirs=[DATA, data_dir])


def cthead() -> np.ndarray:
    meta = json.loads((DATA / "cthead.json").read_text())
    raw = gzip.decompress((DATA / meta["file"]).read_bytes())
    return np.frombuffer(raw, "<u2")


def test_cthead_counts_sum_to_the_voxels_and_equal_numpy(hclient):
    r = hclient.get("/datasets/cthead/histogram", params={"bins": 100})
    assert r.status_code == 200, r.text
    body = r.json()
    vol = cthead()
    assert body["voxels"] == 256 * 256 * 113 == vol.size
    assert sum(body["counts"]) == vol.size and len(body["counts"]) == 100
    assert body["value_range"] == [float(vol.min()), float(vol.max())] == [0.0, 3272.0]
    expected, _ = np.histogram(vol, bins=100, range=(0, 3272))
    assert body["counts"] == expected.tolist()
    assert body["bin_width"] == pytest.approx(32.72) and body["dtype"] == "uint16" and body["log_counts"] is None


def test_a_known_phantom_gives_its_exact_histogram(hclient, data_dir):
    # 10 x 10 x 10 u16, value v in 100 + 10 v for v = 0..9 on 10 v + 1 voxels (a plane of 100 is split unevenly)
    values = np.repeat(np.arange(10, dtype=np.uint16) * 10 + 100, [10 * v + 1 for v in range(10)])
    vol = np.concatenate([values, np.full(1000 - values.size, 190, np.uint16)]).reshape(10, 10, 10)
    write_raw(data_dir, "phantom", vol)  # uncompressed: read through numpy.memmap
    body = hclient.get("/datasets/phantom/histogram", params={"bins": 10, "log": "true"}).json()
    counts = [10 * v + 1 for v in range(10)]
    counts[9] += 1000 - values.size
    assert body["counts"] == counts and body["value_range"] == [100.0, 190.0]
    assert body["log_counts"] == pytest.approx(np.log10(1 + np.array(counts)).tolist(), abs=1e-6)
    # two bins: 100..145 and 145..190 (the last bin is closed)
    assert hclient.get("/datasets/phantom/histogram", params={"bins": 2}).json()["counts"] == \
        [sum(counts[:5]), sum(counts[5:])]


@pytest.mark.parametrize("compress", [False, True])
def test_float_data_skips_non_finite_values(hclient, data_dir, compress):
    rng = np.random.default_rng(7)
    vol = rng.normal(0, 1, (20, 30, 40)).astype(np.float32)
    vol[0, 0, :5] = np.nan
    vol[1, 1, 0] = np.inf
    write_raw(data_dir, "floaty", vol, compress)
    body = hclient.get("/datasets/floaty/histogram", params={"bins": 64}).json()
    finite = vol[np.isfinite(vol)]
    assert body["nonfinite"] == 6 and body["voxels"] == vol.size and sum(body["counts"]) == finite.size
    assert body["value_range"] == [float(finite.min()), float(finite.max())]
    assert body["counts"] == np.histogram(finite, bins=64, range=(finite.min(), finite.max()))[0].tolist()


def test_gzip_nrrd_with_negative_values(hclient, data_dir):
    vol = (np.arange(6 * 7 * 8, dtype=np.int16) * 37 % 900 - 450).reshape(6, 7, 8)  # [x, y, z]
    nrrd.write(str(data_dir / "signed.nrrd"), vol, {"encoding": "gzip", "endian": "big"}, index_order="F")
    body = hclient.get("/datasets/signed/histogram", params={"bins": 30}).json()
    assert body["dtype"] == "int16" and body["value_range"] == [float(vol.min()), float(vol.max())]
    assert body["counts"] == np.histogram(vol, bins=30, range=(vol.min(), vol.max()))[0].tolist()


@pytest.mark.parametrize("bins", ["0", str(MAX_BINS + 1), "many", "-3"])
def test_bins_out_of_bounds_is_a_422_naming_bins_and_the_limit(hclient, bins):
    r = hclient.get("/datasets/cthead/histogram", params={"bins": bins})
    assert r.status_code == 422
    err = r.json()["error"]
    assert err["field"] == "bins" and err["code"] == "invalid_request"
    if bins == str(MAX_BINS + 1):
        assert str(MAX_BINS) in err["message"]
    assert hclient.get("/datasets/cthead/histogram", params={"bins": MAX_BINS}).status_code == 200


def test_unknown_dataset_is_404(hclient):
    r = hclient.get("/datasets/nothere/histogram")
    assert r.status_code == 404 and r.json()["error"]["field"] == "name"
    assert "nothere" in r.json()["error"]["message"]


def test_cached_per_dataset_until_its_file_changes(hclient, data_dir):
    vol = np.arange(1000, dtype=np.uint16).reshape(10, 10, 10)
    write_raw(data_dir, "cached", vol)
    first = hclient.get("/datasets/cached/histogram", params={"bins": 4}).json()
    passes = histograms.computed
    again = hclient.get("/datasets/cached/histogram", params={"bins": 7}).json()  # integer data: any bins, no pass
    assert histograms.computed == passes and sum(again["counts"]) == 1000
    assert hclient.get("/datasets/cached/histogram", params={"bins": 4}).json() == first
    write_raw(data_dir, "cached", np.zeros((10, 10, 10), np.uint16))
    st = (data_dir / "cached.raw").stat()
    os.utime(data_dir / "cached.raw", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    changed = hclient.get("/datasets/cached/histogram", params={"bins": 4}).json()
    assert histograms.computed == passes + 1 and changed["counts"] == [1000, 0, 0, 0]


def test_truncated_voxels_are_a_422_and_the_service_goes_on(hclient, data_dir):
    vol = np.arange(1000, dtype=np.uint16).reshape(10, 10, 10)
    write_raw(data_dir, "short", vol)
    (data_dir / "short.raw").write_bytes(vol.tobytes()[:1500])
    r = hclient.get("/datasets/short/histogram")
    assert r.status_code == 422 and r.json()["error"]["code"] == "bad_dataset"
    assert "2000 bytes expected, 1500 found" in r.json()["error"]["message"]
    write_raw(data_dir, "shortgz", vol, compress=True)
    (data_dir / "shortgz.raw.gz").write_bytes(gzip.compress(vol.tobytes()[:1500]))
    r = hclient.get("/datasets/shortgz/histogram")
    assert r.status_code == 422 and "1000 values expected, 750 found" in r.json()["error"]["message"]
    assert hclient.get("/datasets/cthead/histogram").status_code == 200
