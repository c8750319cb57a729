# test_bench_transport.py: scripts/bench_transport.py runs against real pools and writes what it says.
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import DATA, REPO
from tests.e2e.conftest import SWPOOL

pytestmark = pytest.mark.e2e


def test_quick_run_measures_every_part_at_every_p(tmp_path):
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    cmd = [sys.executable, str(REPO / "scripts/bench_transport.py"), "--ranks", "1,2", "--rounds", "2",
           "--messages", "200", "--frames", "10", "--swpool", str(SWPOOL), "--data-dir", str(DATA),
           "--out-dir", str(tmp_path)]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    res = json.loads((tmp_path / "transport.json").read_text())
    assert len(res["rounds"]) == 2 and res["settings"]["ranks"] == [1, 2]
    s = res["summary"]
    assert s["socketpair_rtt_us"] > 0 and s["zmq_ipc_rtt_us"] > 0
    assert s["zmq_over_socketpair_us"] == pytest.approx(s["zmq_ipc_rtt_us"] - s["socketpair_rtt_us"])
    assert set(s["pools"]) == {"1", "2"}
    for v in s["pools"].values():
        assert v["ping_ms"] > 0 and v["render_total_ms"] > 0
        # The client's round trip holds the frame the reply times, on the same host's monotonic clock.
        assert v["render_round_trip_ms"] > v["render_total_ms"] and v["render_outside_total_ms"] > 0
    md = (tmp_path / "transport.md").read_text()
    assert "Unix socket pair" in md and "ZeroMQ ipc://" in md and "P = 2: a ping to rank 0" in md
