# test_bench_scaling.py: bench_scaling's JSON on the bundled CThead (64x64 image, P = 1..8), and the model's replay.
#
# The traffic must be exact: the trace's per-rank bytes equal the Communicator's own payload count,
# what the root receives equals what the others send, binary swap makes log2(P) exchanges per rank,
# direct send (the merge's gather) one message per rank with pixels. The module work must add up to
# the serial renderer's: equal at P = 1; above it by at most the strips' shared edge columns for
# full-depth strips (a strip also computes the pixel column beyond its edge that its warp reads);
# at least equal for slabs (no early termination: a back slab cannot know a pixel is opaque).
# The replay must reproduce Eq. (10)'s count of start-ups and bytes on those traces.
from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from tests.conftest import DATA, REPO
from tests.e2e.conftest import SWPOOL

sys.path.insert(0, str(REPO / "scripts"))
import scaling_model  # noqa: E402

pytestmark = pytest.mark.e2e
BENCH = SWPOOL.parent / "bench_scaling"
RANKS = [1, 2, 3, 4, 8]


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    if not BENCH.exists():
        pytest.fail(f"{BENCH} is missing: build the bench_scaling target (cmake --build build --target bench_scaling)")
    out = tmp_path_factory.mktemp("scaling") / "bench.json"
    cmd = [str(BENCH), "--data-dir", str(DATA), "--samples", "cthead", "--methods", "slice,1d,2d,1d-balanced",
           "--ranks", ",".join(map(str, RANKS)), "--grids", "4", "--views", "30:15", "--size", "64",
           "--repeats", "1", "--composite-repeats", "1", "--ert", "1", "--json", str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(out.read_text())


def runs(bench, method=None):
    for view in bench["samples"][0]["views"]:
        for r in view["runs"]:
            if method is None or r["method"] == method:
                yield view, r


def test_every_method_p_and_grid_ran(bench):
    got = {(r["method"], r["P"], tuple(r["grid"])) for _, r in runs(bench)}
    for m in ("slice", "1d", "2d", "1d-balanced"):
        assert {P for (mm, P, _) in got if mm == m} == set(RANKS), m
    assert {g for (m, P, g) in got if m == "2d" and P == 4} >= {(1, 4), (2, 2), (4, 1)}


def test_trace_bytes_equal_the_communicators_count_and_are_conserved(bench):
    for _, r in runs(bench):
        sent = [t["bytes_sent"] for t in r["traffic"]]
        assert sent == [t["communicator_bytes_sent"] for t in r["traffic"]], (r["method"], r["P"])
        assert sum(sent) == sum(t["bytes_received"] for t in r["traffic"]), (r["method"], r["P"])
        assert sum(t["messages_sent"] for t in r["traffic"]) == sum(t["messages_received"] for t in r["traffic"])
        if r["P"] == 1:
            assert sent == [0] and r["traffic"][0]["messages_sent"] == 0


def test_binary_swap_makes_log2_p_exchanges_per_rank(bench):
    checked = 0
    for _, r in runs(bench, "slice"):
        P = r["P"]
        if P & (P - 1) or any(k["empty"] for k in r["ranks"]):
            continue
        for rank, events in enumerate(r["trace"]):
            swaps = [e for e in events if e[0] == "x"]
            assert len(swaps) == int(math.log2(P)), (P, rank)
            # Each exchange gives away the rows the partner keeps: the bytes sent are the partner's received.
            for e in swaps:
                partner = r["trace"][e[1]]
                assert any(p[0] == "x" and p[3] == rank and p[4] == e[2] for p in partner)
        checked += 1
    assert checked >= 2  # P = 2, 4, 8 unless a slab is empty


def test_direct_send_is_one_message_per_rank_with_pixels(bench):
    for _, r in runs(bench, "1d"):
        P, t = r["P"], r["traffic"]
        assert all(x["messages_sent"] == (1 if x["bytes_sent"] > 0 else 0) for x in t[1:])
        assert t[0]["messages_sent"] == 0
        assert t[0]["messages_received"] == sum(1 for x in t[1:] if x["bytes_sent"] > 0) <= P - 1
        if P > 1:
            assert t[0]["messages_received"] >= 1


def test_module_work_sums_to_the_serial_work(bench):
    checked = 0
    for view, r in runs(bench):
        total = sum(k["voxels_composited"] for k in r["ranks"])
        serial = view["serial"]["voxels_composited"]
        assert total >= serial, (r["method"], r["P"], r["grid"])
        if r["P"] == 1:
            assert total == serial, r["method"]
        elif r["grid"][0] == 1:  # full-depth strips: two edge columns per cut at most, one sample per slice
            columns = 2 * (r["P"] - 1) * max(view["inter"]) * max(bench["samples"][0]["dims"])
            assert total - serial <= columns, (r["method"], r["P"])
            # and few of them: the balanced methods' strips cut along v (their usual axis) share whole
            # intermediate rows, 5.1% of the serial samples at P = 8 on this 64x64 image
            assert total <= 1.08 * serial, (r["method"], r["P"])
            checked += 1
    assert checked >= 3 * (len(RANKS) - 1)


def test_replay_counts_eq10_startups_and_bytes(bench):
    # The merge sends each rank's pieces to the root in one message and nothing else (bb38a61: no count
    # Allgather before them), so the replay is Eq. (10) itself: one start-up per piece, every byte once.
    for _, r in runs(bench, "1d"):
        t = r["traffic"]
        startups = scaling_model.replay(r["trace"], scaling_model.Network("ts", 1.0, 0.0, ""), compute_scale=0.0)
        assert startups.composite == pytest.approx(t[0]["messages_received"])
        per_byte = scaling_model.replay(r["trace"], scaling_model.Network("tp", 0.0, 1.0, ""), compute_scale=0.0)
        assert per_byte.composite == pytest.approx(t[0]["bytes_received"])
