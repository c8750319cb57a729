# test_bench_parallel.py: scripts/bench_parallel.py --quick against the real pool (P = 1 and 2, bundled data only).
#
# A smoke test of the benchmark's plumbing (services up and torn down, every row at every P,
# the report files), not of its figures: those are measured, not asserted.
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest

from tests.conftest import DATA, REPO
from tests.e2e.conftest import SWPOOL

pytestmark = pytest.mark.e2e

ROWS = {"cthead/256/drag1", "cthead/256/step10", "cthead/256/twoaxis", "cthead/256/static", "cthead/256/tf-edit"}


def load_bench_parallel():
    """scripts/bench_parallel.py as a module (it is a script, not a package)."""
    spec = importlib.util.spec_from_file_location("bench_parallel", REPO / "scripts/bench_parallel.py")
    bp = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_parallel", bp)  # its dataclasses look their module up
    spec.loader.exec_module(bp)
    return bp


def test_quick_run_writes_every_row_at_every_p(tmp_path):
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    cmd = [sys.executable, str(REPO / "scripts/bench_parallel.py"), "--quick", "--ranks", "1,2",
           "--data-dirs", str(DATA), "--swpool", str(SWPOOL), "--out-dir", str(tmp_path)]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=90)
    assert run.returncode == 0, run.stderr[-3000:]
    res = json.loads((tmp_path / "parallel.json").read_text())
    assert 0 <= res["machine"]["steal_share"] <= 1  # the hypervisor's share, in the header too
    assert "the hypervisor's steal" in (tmp_path / "parallel.md").read_text()
    for key in ("machine", "git_commit", "settings", "targets", "rows", "pools", "summary"):
        assert key in res
    assert res["machine"]["loadavg_end"] and res["settings"]["quick"]
    # Which vector extensions the host has (the same model name has come with and without AVX-512), as
    # /proc/cpuinfo's first CPU says, in the JSON and in the header.
    flags = next(line for line in open("/proc/cpuinfo") if line.startswith("flags")).split(":", 1)[1].split()
    assert res["machine"]["vector_flags"] == [f for f in ("avx2", "fma", "avx512f", "avx512vl", "avx512bw") if f in flags]
    assert isinstance(res["machine"]["cpu_family"], int) and f"family {res['machine']['cpu_family']}" in \
        (tmp_path / "parallel.md").read_text()
    assert set(res["pools"]) == {"1", "2"}
    for p, pool in res["pools"].items():
        assert len(pool["rank_pids"]) == int(p)
        assert all(m["VmRSS"] > 0 for m in pool["memory"]["end"])
        assert set(pool["runs"]) == ROWS and set(pool["metadata_runs"]) == ROWS
        for key, runs in pool["runs"].items():
            row = next(r for r in res["rows"] if r["key"] == key)
            frames = runs[0]["frames"]
            assert len(frames) == len(row["views"])
            for f in frames:  # every frame carries the Server-Timing figures
                assert f["wall_ms"] > 0 and f["pool"]["total"] is not None and f["server"]["server"] is not None
            # ... and when it was sent on CLOCK_MONOTONIC (perf record -k CLOCK_MONOTONIC), in order
            sent = [f["t_mono_us"] for f in frames]
            assert all(isinstance(t, int) for t in sent) and sent == sorted(sent)
            assert sent[-1] - sent[0] >= 1000 * sum(f["wall_ms"] for f in frames[:-1]) * 0.999
        meta = pool["metadata_runs"]["cthead/256/drag1"][0]["frames"]
        assert all("repartitioned" in f and "bytes_moved" in f and len(f["ranks"]) == int(p) for f in meta)
        assert all(isinstance(rk["page_faults"], int) and rk["page_faults"] >= 0 for f in meta for rk in f["ranks"])
    for entry in res["summary"]:
        assert {"1", "2"} <= set(entry["per_p"]) and "2" in entry["ratio"]
        assert entry["per_p"]["2"]["fps"] > 0 and entry["per_p"]["2"]["worst_after_first"] is not None
        assert entry["per_p"]["2"]["worst_after_first"]["t_mono_us"] > 0
    assert "fps P2/P1" in next(e for e in res["summary"] if e["name"] == "drag1")["checks"]
    for entry in res["summary"]:  # the metadata round's page faults: its frames' most faulting ranks
        for s in entry["per_p"].values():
            pf = s["metadata"]["page_faults"]
            assert 0 <= pf["median"] <= pf["max"] <= pf["sum"]
    md = (tmp_path / "parallel.md").read_text()
    assert "Targets (issue 8)" in md and "cthead/256/drag1" in md and "page faults a frame" in md
    assert (tmp_path / "parallel.png").stat().st_size > 10_000


def test_rows_filter_and_both_clients_read_the_same_frames(tmp_path):
    """--rows keeps only the rows it names; the raw-socket client (the default) and http.client give the same
    replies (image bytes and Server-Timing), and every frame says the client's own CPU time."""
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    out = {}
    for client in ("raw", "http.client"):
        cmd = [sys.executable, str(REPO / "scripts/bench_parallel.py"), "--quick", "--ranks", "1", "--metadata-rounds", "0",
               "--rows", "cthead/*/static,*/256/tf-edit", "--client", client,
               "--data-dirs", str(DATA), "--swpool", str(SWPOOL), "--out-dir", str(tmp_path / client)]
        run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=90)
        assert run.returncode == 0, run.stderr[-3000:]
        out[client] = json.loads((tmp_path / client / "parallel.json").read_text())
    for client, res in out.items():
        assert res["settings"]["client"].startswith(client)
        assert {r["key"] for r in res["rows"]} == {"cthead/256/static", "cthead/256/tf-edit"}
        runs = res["pools"]["1"]["runs"]
        assert set(runs) == {"cthead/256/static", "cthead/256/tf-edit"}
        for frames in (r["frames"] for rs in runs.values() for r in rs):
            for f in frames:
                assert f["bytes"] == 256 * 256 * 4  # the whole raw RGBA image was read
                assert f["pool"]["total"] > 0 and f["server"]["pool"] > 0
                assert 0 < f["client_cpu_ms"] < f["wall_ms"]
        assert "client: " + client in (tmp_path / client / "parallel.md").read_text()


def test_raw_client_reads_keep_alive_replies_and_reconnects(tmp_path):
    """The raw client against a stand-in HTTP server: bodies larger than its first buffer, the Server-Timing
    header, several requests on one connection, and a connection the server closed (retried once, counted)."""
    import http.server
    import threading

    sys.path.insert(0, str(REPO / "scripts"))
    import bench_parallel as bp

    body = bytes(range(256)) * 8192  # 2 MiB: more than the client's 1 MiB buffer
    seen: list[tuple[str, bytes]] = []

    class Handler(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def do_POST(self):
            seen.append((self.path, self.rfile.read(int(self.headers["Content-Length"]))))
            self.send_response(200)
            self.send_header("Server-Timing", "total;dur=1.5, pool;dur=2.0, server;dur=2.5")
            self.send_header("Content-Length", str(len(body)))
            if len(seen) == 2:
                self.send_header("Connection", "close")
                self.close_connection = True
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        c = bp.RawClient(server.server_address[1])
        for n in range(3):
            status, timing, data = c._exchange("/render", b'{"n": %d}' % n)
            assert status == 200 and bytes(data) == body
            assert bp.parse_server_timing(timing) == {"total": 1.5, "pool": 2.0, "server": 2.5}
        assert [b for _, b in seen] == [b'{"n": 0}', b'{"n": 1}', b'{"n": 2}']
        assert c.reconnects == 0  # the close after the second reply was seen: the third went on a new connection
        c.connect()
        c.sock.shutdown(__import__("socket").SHUT_RDWR)  # a connection gone under the client
        status, _, data = c._exchange("/render", b"{}")
        assert status == 200 and bytes(data) == body and c.reconnects == 1
        c.close()
    finally:
        server.shutdown()


def test_axis_switches_and_the_distributed_targets():
    """axis_switches finds the frames whose principal axis (from the metadata round) changes, in every timed
    round, against that round's median; checks() applies the distributed residency's targets (fps P2/P1 >= 1.2,
    axis switch <= 3x) instead of the replicated ones when asked."""
    bp = load_bench_parallel()

    def frames(walls):
        return {"frames": [{"wall_ms": w, "pool": {}} for w in walls]}

    meta = [{"frames": [{"partition": {"principal_axis": a}} for a in "zzzxxx"]}]
    runs = [frames([2, 2, 2, 5, 2, 2]), frames([2, 2, 2, 9, 2, 2])]
    sw = bp.axis_switches(runs, meta)
    assert sw["count"] == 1
    assert sw["worst"]["index"] == 3 and sw["worst"]["round"] == 1 and sw["worst"]["axes"] == "z -> x"
    assert sw["worst"]["ratio_to_median"] == pytest.approx(9 / 2)
    assert bp.axis_switches(runs, [{"frames": [{"partition": {"principal_axis": "z"}}] * 6}]) is None

    p1 = {"fps": 100.0, "median_ms": 2.0, "first_pass": {"ratio_to_median_after_first": 1.0}}
    p2 = {"fps": 130.0, "median_ms": 2.0, "worst_after_first": {"ratio_to_median": 2.5}, "axis_switches": sw}
    entry = {"kind": "orbit", "name": "drag1", "size": 256, "per_p": {1: p1, 2: p2}, "ratio": {2: 1.3}}
    dist = bp.checks(entry, distributed=True)
    assert set(dist) == {"fps P2/P1", "axis switch P2"}
    assert dist["fps P2/P1"]["ok"] and not dist["axis switch P2"]["ok"]
    repl = bp.checks(entry)
    assert {"fps P2/P1", "hitch P2", "axis stall P1"} <= set(repl) and not repl["fps P2/P1"]["ok"]


def test_cpu_label_names_the_vector_extensions():
    """The header's CPU: name, family and model, and the vector extensions found; results written before the
    fields existed keep their name alone."""
    bp = load_bench_parallel()
    assert bp.cpu_label({"cpu": "AMD EPYC"}) == "AMD EPYC"
    assert bp.cpu_label({"cpu": "AMD EPYC", "cpu_family": 26, "cpu_model": 2, "vector_flags": ["avx2", "fma"]}) == \
        "AMD EPYC, family 26 model 2, avx2 fma"
    assert bp.cpu_label({"cpu": "x", "cpu_family": 6, "cpu_model": 1, "vector_flags": []}) == "x, family 6 model 1, no AVX2"
    info = bp.cpu_info()
    assert set(info["vector_flags"]) <= set(bp.VECTOR_FLAGS) and info["cpu_family"] is not None
