# test_loadtest_report.py: scripts/loadtest_report.py's reading of issue 9's 8-against-1 target from
# loadtest_suite.py's interleaved rounds (rounds.json): the median over rounds decides, every round is listed.
from __future__ import annotations

import json
import shutil
import sys

from tests.conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
import loadtest_report  # noqa: E402


def rounds(ratios: list[float], p50_1: float = 4.0, p95_8: float = 30.0) -> dict:
    out = []
    for r in ratios:
        one = {"fps": 200.0, "p50_ms": p50_1, "p95_ms": 5.0, "errors": 0}
        eight = {"fps": 200.0 * r, "p50_ms": 20.0, "p95_ms": p95_8, "errors": 0}
        out.append({"rest1": one, "rest8": eight, "rest8_over_rest1": r, "p95_8_over_p50_1": p95_8 / p50_1})
    return {"tool": "scripts/loadtest_suite.py", "seconds": 10, "rounds": out}


def test_the_median_round_decides_and_every_round_is_listed():
    text = loadtest_report.ratio_rounds_text(rounds([1.4, 1.62, 1.55]))
    assert "3 interleaved rounds" in text and "median 1.55x" in text and "worst 1.40x" in text
    assert "rounds 1.40, 1.62, 1.55" in text and "met by the median, 2 of 3 rounds" in text
    assert "median 7.5x" in text and "target within 8x: met" in text
    low = loadtest_report.ratio_rounds_text(rounds([1.2, 1.3, 1.6], p95_8=40.0))
    assert "median 1.30x" in low and "not met by the median, 1 of 3 rounds" in low and "within 8x: not met" in low


def test_the_readme_carries_the_rounds_beside_the_single_rows(tmp_path):
    for name in ("rest1", "rest8"):  # the committed runs of the suite
        shutil.copy(REPO / "results/loadtest" / f"{name}.json", tmp_path)
    loadtest_report.write_readme(tmp_path, loadtest_report.load(tmp_path))
    without = (tmp_path / "README.md").read_text()
    assert "the rows above (one run each)" in without and "interleaved rounds after the rows" not in without
    (tmp_path / "rounds.json").write_text(json.dumps(rounds([1.5, 1.7, 1.6])))
    loadtest_report.write_readme(tmp_path, loadtest_report.load(tmp_path))  # rounds.json is not a run
    text = (tmp_path / "README.md").read_text()
    assert "interleaved rounds after the rows (`rounds.json`" in text and "median 1.60x" in text
    assert text.count("| `rest") == 2
