# test_loadtest.py: scripts/loadtest.py for short bounded runs against the real service and pool
# (tests/e2e/conftest.py's `service`, or one of its own): 2 REST + 2 WebSocket clients for about 5 s; 6
# viewers dragging together; 12 REST clients against a queue of 2.
#
# Tests of the script's plumbing and of what it reports (frames, zero errors, every field issue 9 names),
# and of issue 9's rules with the real pool (every viewer at least half the median's frames and its still
# frame within 1 s; refusals 503 + Retry-After while frames are served); the speed figures are measured
# (results/loadtest/), not asserted.
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import REPO
from tests.e2e.conftest import start_service, stop_service

pytestmark = pytest.mark.e2e

SECONDS = 5
POOL_STAGES = ("start_lag", "classify", "plan", "repartition", "render", "warp", "composite", "encode", "total")
SERVER_STAGES = ("queue", "pool", "server")


def test_short_run_reports_frames_no_errors_and_every_field(service, tmp_path):
    out, png = tmp_path / "load.json", tmp_path / "load.png"
    cmd = [sys.executable, str(REPO / "scripts/loadtest.py"), "--url", service.url, "--rest", "2", "--ws", "2",
           "--seconds", str(SECONDS), "--dataset", "cthead", "--size", "128x128", "--format", "png",
           "--orbit-step", "2", "--ws-hz", "30", "--json", str(out), "--plot", str(png)]
    t0 = time.monotonic()
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    took = time.monotonic() - t0
    assert run.returncode == 0, run.stderr[-3000:]
    assert took < SECONDS + 30, took                      # bounded: it stops by itself
    assert "total" in run.stdout and "rest0" in run.stdout and "ws1" in run.stdout  # the table

    res = json.loads(out.read_text())
    assert res["seconds"] == SECONDS and res["args"]["rest"] == 2 and res["args"]["ws"] == 2
    # frames, and zero errors
    assert res["total"]["frames"] > 0 and res["total"]["fps"] > 0
    assert res["errors"]["total"] == 0 and res["errors"]["by_status_code"] == [], res["errors"]
    for key in ("p50", "p95", "p99"):
        assert res["total"]["latency_ms"][key] > 0
    # per client: frames/s and latency percentiles
    clients = res["clients"]
    assert sorted((c["kind"], c["id"]) for c in clients) == [("rest", 0), ("rest", 1), ("ws", 0), ("ws", 1)]
    starts = {c["start_azimuth"] for c in clients if c["kind"] == "rest"}
    assert len(starts) == 2                               # each from its own starting angle
    for c in clients:
        assert c["frames"] > 0 and c["fps"] > 0 and c["errors"] == 0, c
        assert all(c["latency_ms"][k] > 0 for k in ("p50", "p95", "p99")), c
    # per kind: frames/s and per-stage medians from the frames' own timings
    for kind in ("rest", "ws"):
        block = res[kind]
        assert block["frames"] > 0 and block["fps"] > 0 and block["fps_per_client"]["min"] > 0
        assert all(block["latency_ms"][k] > 0 for k in ("p50", "p95", "p99"))
        stages = block["stages_ms"]
        for s in POOL_STAGES + SERVER_STAGES + ("overhead",):
            assert s in stages, (kind, s)
        for s in ("render", "warp", "encode", "total", "pool", "server"):
            assert stages[s] is not None and stages[s] > 0, (kind, s, stages)
        for s in ("queue", "repartition", "composite", "overhead"):
            assert stages[s] is not None and stages[s] >= 0, (kind, s, stages)
    # WebSocket: received, coalesced, how far behind, rest -> still
    ws = res["ws"]
    assert ws["updates_sent"] > 0 and ws["frames_received"] == res["ws"]["frames"] > 0
    assert ws["frames_interactive"] > 0 and ws["frames_still"] >= 2
    assert ws["frames_coalesced"] >= 0
    for key in ("behind_updates", "behind_ms"):
        assert ws[key]["p50"] is not None and ws[key]["p50"] >= 0 and ws[key]["p95"] >= 0
    assert ws["still_missing"] == 0 and ws["rest_to_still_ms"]["max"] > 0
    for c in (c for c in clients if c["kind"] == "ws"):
        assert c["connected"] and c["still_received"] and c["rest_to_still_ms"] > 0
        assert c["frames_received"] > 0 and c["updates_sent"] > 0 and c["frames_coalesced"] >= 0
        assert c["behind_updates"]["p95"] is not None and c["behind_ms"]["p95"] is not None
    # memory before and after: the server (the listener on the port) and the pool's ranks
    assert res["service"]["server_pid"] == service.proc.pid
    ranks = set(service.rank_pids())
    for when in ("before", "after"):
        m = res["memory"][when]
        assert m is not None, res["memory"]
        assert m["server"]["pid"] == service.proc.pid and m["server"]["rss_bytes"] > 0
        assert {r["pid"] for r in m["ranks"]} == ranks and len(ranks) == 2
        assert all(r["rss_bytes"] > 0 for r in m["ranks"]) and m["pool_rss_bytes"] > 0
    # where the CPU went: the server, each rank, the load test itself (its REST clients on raw HTTP/1.1)
    assert res["args"]["client"] == "raw"
    cpu = res["cpu"]
    assert cpu["server_s"] > 0 and len(cpu["ranks_s"]) == 2 and all(x is not None and x >= 0 for x in cpu["ranks_s"])
    assert cpu["loadtest_s"] > 0 and cpu["ms_per_frame"]["server"] > 0 and cpu["ms_per_frame"]["loadtest"] > 0
    assert len(cpu["ms_per_frame"]["by_rank"]) == 2 and all(x is not None and x >= 0 for x in cpu["ms_per_frame"]["by_rank"])
    assert "CPU: server" in run.stdout
    # the host's other work meanwhile: at least what the run's own processes took was busy, the rest is others'
    assert cpu["host_busy_s"] >= cpu["total_s"] * 0.9, cpu
    assert cpu["others_s"] >= 0 and cpu["others_cores"] >= 0 and cpu["others_cores_max"] >= 0
    rows = cpu["series"]
    assert len(rows) >= SECONDS * 2, len(rows)            # every 0.25 s (some may be cut by a late loop turn)
    assert all(len(r) == 5 and r[1] >= 0 and r[2] >= 0 and r[3] >= 0 and r[4] >= 0 for r in rows), rows[:3]
    assert [r[0] for r in rows] == sorted(r[0] for r in rows) and rows[-1][0] <= SECONDS + 0.5
    assert any(r[2] > 0 for r in rows)                    # the service's processes worked during the run
    assert "other work on the host meanwhile" in run.stdout
    # how the pool served the frames: from frame-parallel batches (one rank each) or all ranks together
    for kind in ("rest", "ws"):
        b = res[kind]["batches"]
        assert b["frames"] == res[kind]["frames"] and b["batched"] + b["together"] == b["frames"], (kind, b)
        assert sum(b["frames_by_batch_size"].values()) == sum(b["frames_by_rank"].values()) == b["batched"]
    # refusals (none here: the queue never fills)
    assert res["refusals"]["count"] == 0 and res["refusals"]["with_retry_after"] == 0
    # latency over time, for the plot
    assert len(res["series"]) == res["total"]["frames"]
    assert png.stat().st_size > 10_000


def test_httpx_client_still_works(service, tmp_path):
    """--client httpx (the https:// path) against the same service: frames, no errors."""
    out = tmp_path / "httpx.json"
    cmd = [sys.executable, str(REPO / "scripts/loadtest.py"), "--url", service.url, "--rest", "2", "--ws", "0",
           "--seconds", "2", "--size", "64x64", "--client", "httpx", "--loop", "asyncio", "--json", str(out)]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=90)
    assert run.returncode == 0, run.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["args"]["client"] == "httpx" and res["total"]["frames"] > 0 and res["errors"]["total"] == 0


def test_warm_service_loads_every_client_and_refuses_a_dead_url(service):
    """loadtest.warm_service (the suite's, the batches' and the A/B script's warm-up): every warm-up client
    renders, nothing fails; a URL with no service behind it is an error, not a silent cold run."""
    sys.path.insert(0, str(REPO / "scripts"))
    import loadtest
    res = loadtest.warm_service(service.url, seconds=1.0, pause_s=0.0)
    assert res["total"]["clients"] == loadtest.WARM_CLIENTS
    assert min(c["frames"] for c in res["clients"]) >= 1
    assert res["errors"]["total"] == 0
    with pytest.raises(SystemExit, match="no service at"):
        loadtest.warm_service("http://127.0.0.1:9", seconds=0.5, pause_s=0.0)


def test_clients_waiting_together_are_served_in_batches_by_every_rank(service, tmp_path):
    """4 REST clients keep requests waiting: the pool serves them in frame-parallel batches, one frame per rank,
    and the load test counts them (the Server-Timing `batch` entry); the ranks wait inside MPI yielding their
    core (the supervisor's mpi_yield_when_idle reaches every rank)."""
    out = tmp_path / "batches.json"
    cmd = [sys.executable, str(REPO / "scripts/loadtest.py"), "--url", service.url, "--rest", "4", "--ws", "0",
           "--seconds", "3", "--size", "128x128", "--json", str(out)]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=90)
    assert run.returncode == 0, run.stderr[-3000:]
    res = json.loads(out.read_text())
    b = res["rest"]["batches"]
    assert res["errors"]["total"] == 0 and b["frames"] == res["total"]["frames"] > 0
    assert b["batched"] > 0 and set(b["frames_by_rank"]) == {"0", "1"}, b
    assert all(int(n) >= 2 for n in b["frames_by_batch_size"]), b
    assert "frames from frame-parallel batches" in run.stdout
    for pid in service.rank_pids():
        env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        assert b"OMPI_MCA_mpi_yield_when_idle=1" in env, pid


def run_loadtest(url: str, out: Path, *args: str, seconds: int = 3) -> dict:
    cmd = [sys.executable, str(REPO / "scripts/loadtest.py"), "--url", url, "--seconds", str(seconds),
           "--size", "128x128", "--json", str(out), *args]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(out.read_text())


def test_websocket_viewers_dragging_together_share_the_frames_and_each_gets_its_still(service, tmp_path):
    """Issue 9's fairness and rest rules with the real pool: 6 viewers dragging at once each get at least half
    the median viewer's frames, and each its still frame within 1 s of resting."""
    res = run_loadtest(service.url, tmp_path / "ws.json", "--rest", "0", "--ws", "6", "--ws-hz", "60")
    viewers = [c for c in res["clients"] if c["kind"] == "ws"]
    assert len(viewers) == 6 and all(c["connected"] for c in viewers), viewers
    frames = sorted(c["frames"] for c in viewers)
    median = frames[len(frames) // 2]
    assert frames[0] >= 0.5 * median > 0, frames
    assert all(c["still_received"] and 0 < c["rest_to_still_ms"] <= 1000 for c in viewers), \
        [(c["still_received"], c["rest_to_still_ms"]) for c in viewers]
    assert res["errors"]["total"] == 0, res["errors"]


def test_clients_beyond_the_queue_get_503_with_retry_after_and_the_others_are_served(tmp_path):
    """The 429/503 path with the real pool: 12 REST clients that ignore Retry-After against a queue of 2
    are refused with 503 + Retry-After (held busy_answer_delay_s, not answered at once), while frames keep
    being served; no other error."""
    svc = start_service(tmp_path, SHEARWATER_MAX_QUEUE_DEPTH="2", SHEARWATER_BUSY_ANSWER_DELAY_S="0.05")
    try:
        res = run_loadtest(svc.url, tmp_path / "busy.json", "--rest", "12", "--ws", "0", "--retry-after", "ignore")
    finally:
        stop_service(svc)
    refused = res["refusals"]
    assert refused["count"] > 0 and refused["with_retry_after"] == refused["count"], refused
    assert refused["latency_ms"]["p50"] >= 50, refused       # held, not answered at once
    assert res["total"]["frames"] > 0 and min(c["frames"] for c in res["clients"]) > 0, res["total"]
    assert [e["status"] for e in res["errors"]["by_status_code"]] == ["503"], res["errors"]
    assert res["errors"]["by_status_code"][0]["count"] == refused["count"]
