# test_serial_ab.py: scripts/serial_ab.py runs two builds' bench_error_vs_time in turn and compares one row
# over another in the same process; its table parsing, its error for a missing row, its JSON.
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import DATA, REPO
from tests.e2e.conftest import SWPOOL

sys.path.insert(0, str(REPO / "scripts"))
import serial_ab  # noqa: E402

pytestmark = pytest.mark.e2e
BENCH = SWPOOL.parent / "bench_error_vs_time"


def test_parse_rows_reads_labels_with_spaces_and_skips_the_rest():
    text = ("  config                                          ms      RMSE       max    voxels   vs serial\n"
            "  serial ert=1 minop=0                          2.47     8.015    149.78  8.36e+05\n"
            "  serial ert=0.99 minop=0 slice_samples=2 post      3.53     3.995    190.85  6.66e+05\n"
            "  reference: step 0.25, median 229 ms/view\n")
    rows = serial_ab.parse_rows(text)
    assert rows == {"serial ert=1 minop=0": {"ms": 2.47, "rmse": 8.015},
                    "serial ert=0.99 minop=0 slice_samples=2 post": {"ms": 3.53, "rmse": 3.995}}


def test_one_build_against_itself_gives_each_row_its_pixels_and_a_ratio(tmp_path):
    if not BENCH.exists():
        pytest.fail(f"{BENCH} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    out = tmp_path / "ab.json"
    cmd = [sys.executable, str(REPO / "scripts/serial_ab.py"), "--a", str(BENCH), "--b", str(BENCH), "--rounds", "2",
           "--repeats", "1", "--cpu", "0", "--data", str(DATA), "--json", str(out)]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    res = json.loads(out.read_text())
    for key in ("a", "b"):
        rounds = res["rounds"][key]
        assert [r["round"] for r in rounds] == [0, 1]
        for r in rounds:
            assert r["base_ms"] > 0 and r["row_ms"] > 0 and r["ratio"] == pytest.approx(r["row_ms"] / r["base_ms"])
            # Deterministic images: the bundled CThead's exact default and post-classified slice_samples 2 rows.
            assert r["base_rmse"] == pytest.approx(8.015, abs=1e-3)
            assert r["row_rmse"] == pytest.approx(3.995, abs=1e-3)
        s = res["summary"][key]
        assert s["pixels_steady"] and s["ratio_min"] <= s["ratio_median"] <= s["ratio_max"]
    assert res["summary"]["b_over_a"] == pytest.approx(res["summary"]["b"]["ratio_median"] /
                                                       res["summary"]["a"]["ratio_median"])
    assert "B / A:" in run.stdout and "round 1 b:" in run.stdout


def test_a_row_the_bench_does_not_print_is_named(tmp_path):
    if not BENCH.exists():
        pytest.fail(f"{BENCH} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    cmd = [sys.executable, str(REPO / "scripts/serial_ab.py"), "--a", str(BENCH), "--b", str(BENCH), "--rounds", "1",
           "--repeats", "1", "--cpu", "0", "--data", str(DATA), "--row", "serial ert=0.99 no such row"]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert run.returncode != 0
    assert "printed no row ['serial ert=0.99 no such row']" in run.stderr
