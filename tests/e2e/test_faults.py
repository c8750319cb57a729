# test_faults.py: faults against the real service and pool (issue 10): a worker rank, rank 0 and mpirun killed
# mid-stream (a WebSocket client dragging) and mid-repartition (distributed residency, REST orbit), the
# pool stopped (SIGSTOP), an upload cut off halfway, and a disk that fills while a data set is
# decompressed (a 32 MiB tmpfs as the pool's cache folder). Each case asserts what the client sees,
# measures the time to recovery, and checks that no stored data set or setting is lost: the upload
# folder hashes the same, an uploaded data set renders the same bytes, the rank count is unchanged.
#
# The observations go to results/reliability/faults.json (results/reliability.md quotes them).
from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from app.supervisor import alive, descendants
from tests.conftest import REPO
from tests.e2e.conftest import RANKS, start_service, stop_service
from tests.e2e.test_stream_e2e import receive, update, ws_url
from tests.server.test_datasets_route import raw_upload

pytestmark = pytest.mark.e2e

RECOVERY_S = 30
MEMORY_LIMIT_MB = 1024  # the faulty service's swpool --memory-limit-mb
OBSERVED: dict[str, dict] = {}
RESULTS = REPO / "results" / "reliability" / "faults.json"
KEPT = {"dataset": "kept", "width": 64, "height": 64, "transfer_function": "linear-grey",
        "view": {"azimuth": 30, "elevation": 10}}


def save_observed() -> None:
    """Merges this run's observations into results/reliability/faults.json."""
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    old = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    RESULTS.write_text(json.dumps({**old, **OBSERVED}, indent=2, sort_keys=True) + "\n")


def folder_digest(folder: Path) -> dict[str, str]:
    """sha256 of every file under `folder`, by relative path."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def upload_kept(service) -> bytes:
    """Stores the data set every case checks afterwards; returns its reference image."""
    vol = (np.arange(24 * 20 * 16) % 251).astype(np.uint8).reshape(24, 20, 16)
    with service.http() as c:
        r = c.post("/datasets", files=raw_upload(vol), data={"name": "kept"})
        assert r.status_code == 201, r.text
        r = c.post("/render", json=KEPT)
        assert r.status_code == 200, r.text
        return r.content


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    """The service with the distributed residency (a view change repartitions) and one upload stored."""
    svc = start_service(tmp_path_factory.mktemp("faults"), SHEARWATER_RESIDENCY="distributed",
                        SHEARWATER_POOL_CACHE_DIR=str(tmp_path_factory.mktemp("cache")),
                        SHEARWATER_MEMORY_LIMIT_MB=str(MEMORY_LIMIT_MB))
    try:
        svc.reference = upload_kept(svc)
        yield svc
    finally:
        stop_service(svc)
        save_observed()


def assert_nothing_lost(service, digest: dict[str, str]) -> None:
    assert folder_digest(service.upload_dir) == digest, "the upload folder changed"
    with service.http() as c:
        r = c.post("/render", json=KEPT)
        assert r.status_code == 200, r.text
        assert r.content == service.reference, "the uploaded data set renders differently"
    assert service.health()["pool"]["ranks"] == RANKS


# --- what to kill
def _rank_of(pid: int) -> int | None:
    try:
        env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return None
    for item in env:
        if item.startswith(b"OMPI_COMM_WORLD_RANK="):
            return int(item.split(b"=", 1)[1])
    return None


def _mpirun(service) -> int:
    pid = service.health()["pool"]["pid"]
    for p in [pid] + descendants(pid):
        try:
            exe = Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            continue
        if os.path.basename(exe) in (b"mpirun", b"orterun", b"mpiexec"):
            return p
    return pid


TARGETS = {
    "worker rank": lambda svc: next(p for p in svc.rank_pids() if _rank_of(p) == RANKS - 1),
    "rank 0": lambda svc: next(p for p in svc.rank_pids() if _rank_of(p) == 0),
    "mpirun": _mpirun,
}


# --- what the client is doing when it happens
class Dragging:
    """A WebSocket client dragging the view (a moving update every 40 ms) and reading what comes back."""

    def __init__(self, service):
        self._connection = connect(ws_url(service), max_size=None)
        self.ws = self._connection.__enter__()
        self.frames: list[tuple[float, int]] = []      # (time, azimuth) of frames received
        self.errors: list[tuple[float, dict]] = []     # (time, message) of error messages
        self.closed: tuple[float, str] | None = None
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._send, daemon=True),
                         threading.Thread(target=self._read, daemon=True)]
        for t in self._threads:
            t.start()

    def _send(self):
        az = 0
        while not self._stop.is_set():
            try:
                self.ws.send(update(az % 360, moving=True, width=64, height=64))
            except Exception:  # noqa: BLE001 - the connection closed: _read records how
                return
            az += 3
            time.sleep(0.04)

    def _read(self):
        while not self._stop.is_set():
            try:
                header, image = receive(self.ws, timeout=1.0)
            except TimeoutError:
                continue
            except Exception as e:  # noqa: BLE001 - closed
                self.closed = (time.monotonic(), repr(e))
                return
            if image is not None:
                self.frames.append((time.monotonic(), header["view"]["azimuth"]))
            elif header.get("type") == "error":
                self.errors.append((time.monotonic(), header))

    def running(self, n: int = 3) -> None:
        deadline = time.monotonic() + RECOVERY_S
        while len(self.frames) < n:
            assert time.monotonic() < deadline, "no frames before the fault"
            time.sleep(0.05)

    def recovered_after(self, t_kill: float) -> float:
        """Seconds from the fault to the first frame after the stream reported it (the stream carries on by
        itself; frames already on their way when the fault hit do not count)."""
        deadline = t_kill + RECOVERY_S
        while True:
            reported = [t for t, _ in self.errors if t > t_kill]
            after = [t for t, _ in self.frames if reported and t > reported[0]]
            if after:
                return after[0] - t_kill
            assert self.closed is None, f"the stream closed: {self.closed}"
            assert time.monotonic() < deadline, f"the stream did not recover: errors {self.errors[-3:]}"
            time.sleep(0.05)

    def seen(self, t_kill: float) -> str:
        errs = [e for t, e in self.errors if t > t_kill]
        assert errs, "the stream did not report the outage"
        e = errs[0]
        assert e["status"] == 503 and e["error"]["code"] == "unavailable", e
        return f'WS error message: status {e["status"]}, {e["error"]["code"]}: {e["error"]["message"]}'

    def close(self):
        self._stop.set()
        self._connection.__exit__(None, None, None)


class Orbiting:
    """A REST client orbiting (a new azimuth every request: the distributed residency repartitions)."""

    def __init__(self, service):
        self.client = httpx.Client(base_url=service.url, timeout=60)
        self.replies: list[tuple[float, float, int, dict]] = []  # (sent, answered, status, error body)
        self.repartitions = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        az = 0
        while not self._stop.is_set():
            az += 7
            t0 = time.monotonic()
            r = self.client.post("/render?metadata=true", json={"dataset": "cthead", "width": 64, "height": 64,
                                                                  "method": "1d", "view": {"azimuth": az % 360}})
            body = r.json()
            if r.status_code == 200:
                self.repartitions += bool(body["metadata"].get("repartitioned"))
            else:
                time.sleep(0.05)
            self.replies.append((t0, time.monotonic(), r.status_code, body if r.status_code != 200 else {}))

    def running(self, n: int = 3) -> None:
        deadline = time.monotonic() + RECOVERY_S
        while sum(1 for *_, s, _ in self.replies if s == 200) < n:
            assert time.monotonic() < deadline, f"no renders before the fault: {self.replies[-3:]}"
            time.sleep(0.05)

    def recovered_after(self, t_kill: float) -> float:
        deadline = t_kill + RECOVERY_S
        while True:
            ok = [a for s0, a, st, _ in self.replies if s0 > t_kill and st == 200]
            if ok:
                return ok[0] - t_kill
            assert time.monotonic() < deadline, f"the renders did not recover: {self.replies[-3:]}"
            time.sleep(0.05)

    def seen(self, t_kill: float) -> str:
        failed = [(st, body) for s0, a, st, body in self.replies if a > t_kill and st != 200]
        assert failed, "no request saw the outage"
        statuses = sorted({st for st, _ in failed})
        assert statuses == [503], failed[:3]
        e = failed[0][1]["error"]
        assert e["code"] == "unavailable" and e["message"], e
        return f"HTTP {statuses} ({len(failed)} requests), {e['code']}: {e['message']}"

    def close(self):
        self._stop.set()
        self._thread.join(60)
        self.client.close()


CLIENTS = {"mid-stream": Dragging, "mid-repartition": Orbiting}


@pytest.mark.parametrize("phase", list(CLIENTS))
@pytest.mark.parametrize("target", list(TARGETS))
def test_a_killed_process_is_recovered_from_and_nothing_is_lost(faulty, target, phase):
    digest = folder_digest(faulty.upload_dir)
    before = faulty.health()["pool"]
    client = CLIENTS[phase](faulty)
    try:
        client.running()
        victim = TARGETS[target](faulty)
        t_kill = time.monotonic()
        os.kill(victim, signal.SIGKILL)
        recovery = client.recovered_after(t_kill)
        seen = client.seen(t_kill)
        repartitions = getattr(client, "repartitions", None)
    finally:
        client.close()
    after = faulty.wait_up(newer_than=before["generation"])
    assert after["pool"]["restarts"] > before["restarts"]
    assert not alive(victim)
    assert_nothing_lost(faulty, digest)
    if phase == "mid-repartition":
        assert repartitions, "the orbit did not repartition (distributed residency)"
    OBSERVED[f"kill {target} {phase}"] = {"client sees": seen, "recovery_s": round(recovery, 2),
                                          "pool restarts": after["pool"]["restarts"] - before["restarts"]}


@pytest.mark.parametrize("resume", ["SIGCONT", "left stopped"])
def test_a_stopped_pool_is_reported_and_recovered_from(faulty, resume):
    digest = folder_digest(faulty.upload_dir)
    before = faulty.health()["pool"]
    timeout_s = 2.0  # SHEARWATER_HEARTBEAT_TIMEOUT_S of the e2e service
    stopped = faulty.rank_pids() + [_mpirun(faulty)]
    t_stop = time.monotonic()
    for pid in stopped:
        os.kill(pid, signal.SIGSTOP)
    try:
        while True:
            r = httpx.get(faulty.url + "health", timeout=5)
            if r.status_code != 200:
                break
            assert time.monotonic() - t_stop < 4 * timeout_s, "/health stayed ok with every rank stopped"
            time.sleep(0.1)
        noticed = time.monotonic() - t_stop
        body = r.json()
        assert r.status_code == 503 and body["status"] in ("unresponsive", "starting", "unavailable"), body
        assert noticed < timeout_s + 1.5, noticed  # the timeout, one heartbeat interval and the poll
        seen = f"/health {r.status_code} {body['status']}: {body['pool']['last_error']}"
        if resume == "SIGCONT":
            for pid in stopped:
                os.kill(pid, signal.SIGCONT)
        t_resume = time.monotonic()
        after = faulty.wait_up(timeout=RECOVERY_S, newer_than=0 if resume == "SIGCONT" else before["generation"])
        recovery = time.monotonic() - t_stop
    finally:
        for pid in stopped:
            try:
                os.kill(pid, signal.SIGCONT)
            except OSError:
                pass
    assert_nothing_lost(faulty, digest)
    OBSERVED[f"SIGSTOP pool, {resume}"] = {
        "client sees": seen, "not ok after_s": round(noticed, 2), "recovery_s": round(recovery, 2),
        "resumed after_s": round(t_resume - t_stop, 2),
        "pool restarts": after["pool"]["restarts"] - before["restarts"]}


def test_an_upload_cut_off_halfway_stores_nothing(faulty):
    digest = folder_digest(faulty.upload_dir)
    vol = np.zeros((64, 64, 64), np.uint8)
    request = httpx.Request("POST", faulty.url + "datasets", files=raw_upload(vol), data={"name": "cut"},
                            headers={"X-Progress-Id": "cut-off-upload-1"})
    body = request.read()
    head = (f"POST /datasets HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: {request.headers['content-type']}\r\n"
            f"Content-Length: {len(body)}\r\nX-Progress-Id: cut-off-upload-1\r\n\r\n").encode()
    port = int(faulty.url.rsplit(":", 1)[1].strip("/"))
    with socket.create_connection(("127.0.0.1", port)) as s:
        s.sendall(head + body[: len(body) // 2])
        time.sleep(0.5)
    t_cut = time.monotonic()
    while True:
        progress = httpx.get(faulty.url + "progress/cut-off-upload-1", timeout=5).json()
        if progress.get("state") == "failed":
            break
        assert time.monotonic() - t_cut < 10, progress
        time.sleep(0.1)
    assert folder_digest(faulty.upload_dir) == digest, "a partial file stayed"
    names = {d["name"] for d in httpx.get(faulty.url + "datasets", timeout=10).json()["datasets"]}
    assert "cut" not in names
    assert_nothing_lost(faulty, digest)
    OBSERVED["upload cut off halfway"] = {
        "client sees": f"connection closed by the client; GET /progress/{{id}}: {progress['state']}: {progress['message']}",
        "failed after_s": round(time.monotonic() - t_cut, 2)}


def rss(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError(f"no VmRSS for {pid}")


def test_a_frame_beyond_the_memory_limit_is_refused_413_without_allocating(faulty):
    """Issue 10 item 4: 8192 x 8192 float asks about 3 GiB of image buffers per rank, over the 1 GiB limit."""
    digest = folder_digest(faulty.upload_dir)
    ranks = faulty.rank_pids()
    before = [rss(p) for p in ranks]
    huge = {"dataset": "cthead", "width": 8192, "height": 8192, "format": "float"}
    with faulty.http(timeout=60) as c:
        t0 = time.monotonic()
        r = c.post("/render", json=huge)
        answered = time.monotonic() - t0
        assert r.status_code == 413, r.text[:300]
        error = r.json()["error"]
        assert error["code"] == "too_large" and error["field"] == "width", error
        assert "--memory-limit-mb" in error["message"] and f"{MEMORY_LIMIT_MB} MiB" in error["message"], error
        grew = max(rss(p) - b for p, b in zip(ranks, before))
        assert grew < 64 << 20, f"a rank grew by {grew} bytes for a refused frame"
        r = c.post("/render", json={**huge, "width": 2048, "height": 2048})
        assert r.status_code == 200 and len(r.content) == 2048 * 2048 * 16, r.text[:300]
        peak = max(rss(p) for p in ranks)
    assert_nothing_lost(faulty, digest)
    OBSERVED["frame beyond the memory limit"] = {
        "client sees": f"HTTP 413 {error['code']} (field {error['field']}): {error['message']}",
        "answered_s": round(answered, 3), "largest rank growth for the refused frame MiB": round(grew / 2**20, 1),
        "largest rank RSS after a 2048x2048 float frame MiB": round(peak / 2**20, 1)}


# --- a disk that fills while a data set is decompressed
def mount_tmpfs(folder: Path, size: str = "16m") -> None:
    folder.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], check=True)


def test_a_disk_that_fills_while_decompressing_gives_a_clear_error_and_keeps_the_rest(tmp_path):
    cache = tmp_path / "cache"
    mount_tmpfs(cache, "32m")  # the bundled CThead's entry (14 MiB, preloaded) and the first upload's fit
    svc = None
    try:
        svc = start_service(tmp_path, SHEARWATER_POOL_CACHE_DIR=str(cache), SHEARWATER_MAX_UPLOAD_BYTES=str(16 << 20))
        ramp = (np.arange(8 << 20) % 251).astype(np.uint8)
        with svc.http(timeout=60) as c:
            first = ramp[: 6 << 20].reshape(128, 128, 384)   # 6 MiB decompressed: fits
            r = c.post("/datasets", files=raw_upload(first, compression="gzip"), data={"name": "first"})
            assert r.status_code == 201, r.text
            wait_progress(c, r.json()["load_progress_id"], "done")
            image = c.post("/render", json={"dataset": "first", "width": 64, "height": 64})
            assert image.status_code == 200
            entries = sorted(p.name for p in cache.iterdir())
            assert [e.split("-")[0] for e in entries] == ["cthead", "first"], entries
            free = os.statvfs(cache).f_bavail * os.statvfs(cache).f_frsize
            (cache / "filler").write_bytes(b"\0" * (free - (3 << 20)))  # 3 MiB left
            digest = folder_digest(svc.upload_dir)
            second = ramp.reshape(128, 128, 512)              # 8 MiB decompressed: the disk fills halfway
            r = c.post("/datasets", files=raw_upload(second, compression="gzip"), data={"name": "second"})
            assert r.status_code == 201, r.text            # stored compressed; the pool decompresses it at load
            t0 = time.monotonic()
            load = wait_progress(c, r.json()["load_progress_id"], "failed")
            failed_after = time.monotonic() - t0
            assert "No space left on device" in load["message"] and "second" in load["message"], load
            assert str(cache) not in load["message"], "no path in a message"
            r = c.post("/render", json={"dataset": "second", "width": 64, "height": 64})
            assert r.status_code == 422, r.text
            error = r.json()["error"]
            assert error["code"] == "bad_dataset" and "No space left on device" in error["message"], error
            assert sorted(p.name for p in cache.iterdir()) == sorted(entries + ["filler"]), "a partial file stayed"
            again = c.post("/render", json={"dataset": "first", "width": 64, "height": 64})
            assert again.status_code == 200 and again.content == image.content, "the earlier data set is intact"
            assert set(digest) <= set(folder_digest(svc.upload_dir)) and all(
                folder_digest(svc.upload_dir)[k] == v for k, v in digest.items())
            assert svc.health()["status"] == "ok"
            (cache / "filler").unlink()                    # room again: the same data set now loads
            r = c.post("/datasets/second/load")
            assert r.status_code == 202, r.text
            wait_progress(c, r.json()["progress_id"], "done")
            r = c.post("/render", json={"dataset": "second", "width": 64, "height": 64})
            assert r.status_code == 200, r.text
        OBSERVED["disk fills while decompressing"] = {
            "client sees": f"load progress failed: {load['message']}; POST /render 422 {error['code']}: "
                           f"{error['message']}", "failed after_s": round(failed_after, 2),
            "recovery": "once space is freed, POST /datasets/second/load loads it and it renders (200)"}
    finally:
        if svc is not None:
            stop_service(svc)
        subprocess.run(["umount", str(cache)], check=False)
    save_observed()


def test_an_upload_beyond_the_free_disk_is_refused_before_writing(tmp_path):
    uploads = tmp_path / "uploads"
    mount_tmpfs(uploads)
    svc = None
    try:
        svc = start_service(tmp_path, SHEARWATER_POOL_CACHE_DIR=str(tmp_path / "cache"),
                            SHEARWATER_MAX_UPLOAD_BYTES=str(32 << 20))
        with svc.http(timeout=60) as c:
            small = (np.arange(32 * 32 * 32) % 251).astype(np.uint8).reshape(32, 32, 32)
            assert c.post("/datasets", files=raw_upload(small), data={"name": "small"}).status_code == 201
            digest = folder_digest(uploads)
            import nrrd
            big = str(tmp_path / "big.nrrd")
            nrrd.write(big, np.zeros((256, 256, 320), np.uint8), {"encoding": "gzip"})  # 20 MiB inflated
            with open(big, "rb") as f:
                r = c.post("/datasets", files={"file": ("big.nrrd", f.read(), "application/octet-stream")},
                           data={"name": "big"})
            assert r.status_code == 507, r.text
            error = r.json()["error"]
            assert error["code"] == "insufficient_storage" and "bytes free" in error["message"], error
            assert folder_digest(uploads) == digest, "nothing of the refused upload was written"
            assert c.post("/render", json={"dataset": "small", "width": 32, "height": 32}).status_code == 200
        OBSERVED["upload beyond the free disk"] = {"client sees": f"HTTP 507 {error['code']}: {error['message']}"}
    finally:
        if svc is not None:
            stop_service(svc)
        subprocess.run(["umount", str(uploads)], check=False)
    save_observed()


def wait_progress(c: httpx.Client, task_id: str, state: str, timeout: float = 60) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        p = c.get(f"/progress/{task_id}").json()
        if p["state"] != "running":
            assert p["state"] == state, p["message"]
            return p
        assert time.monotonic() < deadline, p
        time.sleep(0.1)
