# test_quota.py: the upload and cache disk quota (app/quota.py) and DELETE /datasets/{name}.
from __future__ import annotations

import gzip

import numpy as np
import pytest

from app.quota import CACHE_ENTRY_RE
from app.uploads import stored_files
from tests.server.test_datasets_route import raw_upload, volume


def folder_files(folder):
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def test_an_upload_over_the_quota_is_refused_before_anything_is_written(make_client, fake_pool, tmp_path):
    client = make_client(fake_pool, upload_quota_bytes=4000)
    small = volume(np.uint16, (8, 6, 4))  # 384 bytes
    assert client.post("/datasets", files=raw_upload(small), data={"name": "small"}).status_code == 201
    before = folder_files(tmp_path / "uploads")
    r = client.post("/datasets", files=raw_upload(volume(np.uint16, (16, 16, 8))), data={"name": "big"},
                    headers={"X-Progress-Id": "quota-refused-1"})
    assert r.status_code == 507, r.text
    error = r.json()["error"]
    assert error["code"] == "insufficient_storage" and error["field"] == "file"
    assert "4096 bytes" in error["message"] and "settings.upload_quota_bytes" in error["message"]
    assert folder_files(tmp_path / "uploads") == before, "nothing of the refused upload stays"
    progress = client.get("/progress/quota-refused-1").json()
    assert progress["state"] == "failed" and "upload_quota_bytes" in progress["message"]
    assert client.post("/render", json={"dataset": "small"}).status_code == 200, "the earlier data set is intact"


def test_a_gzip_payload_counts_the_cache_entry_it_will_need(make_client, fake_pool, tmp_path):
    client = make_client(fake_pool, upload_quota_bytes=2000)
    vol = np.zeros((16, 16, 8), np.uint8)  # 2048 bytes, a few dozen compressed
    r = client.post("/datasets", files=raw_upload(vol, compression="gzip"), data={"name": "zeros"})
    assert r.status_code == 507, "its cache entry (2048 bytes) alone is over the quota"
    assert "2048 for the pool's decompression cache" in r.json()["error"]["message"]
    assert folder_files(tmp_path / "uploads") == [".gitignore"] or folder_files(tmp_path / "uploads") == []


def test_cache_entries_are_given_back_least_recently_used_first(make_client, fake_pool, tmp_path):
    client = make_client(fake_pool, upload_quota_bytes=5000)
    cache = tmp_path / "cache"
    cache.mkdir()
    old, recent = cache / "old-2000-17.raw", cache / "recent-2000-18.raw"
    old.write_bytes(b"\0" * 2000)
    recent.write_bytes(b"\0" * 2000)
    import os
    os.utime(old, (1000, 1000))
    (cache / "notes.txt").write_bytes(b"\0" * 500)  # not a cache entry: never removed
    r = client.post("/datasets", files=raw_upload(volume(np.uint16, (8, 8, 8))), data={"name": "fits"})  # 1024 bytes
    assert r.status_code == 201, r.text
    assert not old.exists() and recent.exists() and (cache / "notes.txt").exists()


def test_delete_removes_the_files_the_cache_entries_and_the_pool_copy(make_client, fake_pool, tmp_path):
    client = make_client(fake_pool)
    folder, cache = tmp_path / "uploads", tmp_path / "cache"
    vol = volume(np.uint16, (8, 6, 4))
    for name in ("scan", "scan-2", "scan.b"):
        assert client.post("/datasets", files=raw_upload(vol, compression="gzip"), data={"name": name}).status_code == 201
    cache.mkdir()
    for entry in ("scan-433-1765.raw", "scan-433-1765.raw.tmp77", "scan-2-433-1765.raw", "scan.b-433-1.raw"):
        (cache / entry).write_bytes(b"\0" * 10)
    fake_pool.resident.append("scan")
    r = client.delete("/datasets/scan")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["dataset"] == "scan" and body["unloaded"] is True and body["freed_bytes"] > 20
    assert {"type": "unload"}.items() <= fake_pool.requests[-1].items() and fake_pool.requests[-1]["dataset"] == "scan"
    assert stored_files(folder, "scan") == []
    assert sorted(p.name for p in cache.iterdir()) == ["scan-2-433-1765.raw", "scan.b-433-1.raw"]
    assert len(stored_files(folder, "scan-2")) == 2 and len(stored_files(folder, "scan.b")) == 2
    names = {d["name"] for d in client.get("/datasets").json()["datasets"]}
    assert "scan" not in names and {"scan-2", "scan.b"} <= names
    r = client.post("/render", json={"dataset": "scan"})
    assert r.status_code == 404 and r.json()["error"]["field"] == "dataset"
    assert client.delete("/datasets/scan").status_code == 404
    r = client.post("/datasets", files=raw_upload(vol), data={"name": "scan"})
    assert r.status_code == 201 and r.json()["dataset"]["name"] == "scan", "the name is free again"


def test_delete_refuses_bundled_and_unknown_data_sets(client):
    r = client.delete("/datasets/cthead")
    assert r.status_code == 403 and r.json()["error"]["field"] == "name"
    assert "only uploads" in r.json()["error"]["message"]
    r = client.delete("/datasets/nothing-here")
    assert r.status_code == 404 and '"nothing-here"' in r.json()["error"]["message"]
    assert client.delete("/datasets/a..b").status_code == 404


def test_delete_while_the_pool_is_down_still_deletes(make_client, fake_pool, tmp_path):
    client = make_client(fake_pool)
    assert client.post("/datasets", files=raw_upload(volume()), data={"name": "gone"}).status_code == 201
    fake_pool.state_ = "restarting"
    r = client.delete("/datasets/gone")
    assert r.status_code == 200 and r.json()["unloaded"] is None
    assert stored_files(tmp_path / "uploads", "gone") == []


@pytest.mark.parametrize("entry, name", [("cthead-1234-5678.raw", "cthead"), ("a-2-1234-5678.raw", "a-2"),
                                         ("a-2-1234-5678.raw.tmp42", "a-2"), ("a-1234.raw", None), ("x.txt", None)])
def test_cache_entry_names_as_the_pool_writes_them(entry, name):
    m = CACHE_ENTRY_RE.match(entry)
    assert (m.group("name") if m else None) == name


def test_a_gzip_upload_stays_compressed_in_the_folder(make_client, fake_pool, tmp_path):
    client = make_client(fake_pool)
    vol = np.zeros((32, 32, 8), np.uint8)
    assert client.post("/datasets", files=raw_upload(vol, compression="gzip"), data={"name": "z"}).status_code == 201
    (payload,) = [p for p in stored_files(tmp_path / "uploads", "z") if p.suffix == ".gz"]
    assert gzip.decompress(payload.read_bytes()) == vol.tobytes(order="F")
