# test_bench_parallel.py: scripts/bench_parallel.py --quick against the real pool (P = 1 and 2, bundled data only).
#
# A smoke test of the benchmark's plumbing (services up and torn down, every row at every P,
# the report files), not of its figures: those are measured, not asserted.
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import DATA, REPO
from tests.e2e.conftest import SWPOOL

pytestmark = pytest.mark.e2e

ROWS = {"cthead/256/drag1", "cthead/256/step10", "cthead/256/twoaxis", "cthead/256/static", "cthead/256/tf-edit"}


def test_quick_run_writes_every_row_at_every_p(tmp_path):
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    cmd = [sys.executable, str(REPO / "scripts/bench_parallel.py"), "--quick", "--ranks", "1,2",
           "--data-dirs", str(DATA), "--swpool", str(SWPOOL), "--out-dir", str(tmp_path)]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=90)
    assert run.returncode == 0, run.stderr[-3000:]
    res = json.loads((tmp_path / "parallel.json").read_text())
    for key in ("machine", "git_commit", "settings", "targets", "rows", "pools", "summary"):
        assert key in res
    assert res["machine"]["loadavg_end"] and res["settings"]["quick"]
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
        meta = pool["metadata_runs"]["cthead/256/drag1"][0]["frames"]
        assert all("repartitioned" in f and "bytes_moved" in f and len(f["ranks"]) == int(p) for f in meta)
    for entry in res["summary"]:
        assert {"1", "2"} <= set(entry["per_p"]) and "2" in entry["ratio"]
        assert entry["per_p"]["2"]["fps"] > 0 and entry["per_p"]["2"]["worst_after_first"] is not None
    assert "fps P2/P1" in next(e for e in res["summary"] if e["name"] == "drag1")["checks"]
    md = (tmp_path / "parallel.md").read_text()
    assert "Targets (issue 8)" in md and "cthead/256/drag1" in md
    assert (tmp_path / "parallel.png").stat().st_size > 10_000
