# test_loadtest_cpu.py: scripts/loadtest.py's CPU accounting: the host's busy time (/proc/stat) and what the
# host's other processes took during a run (cpu_use), without a service.
from __future__ import annotations

import sys
import time

from tests.conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
import loadtest  # noqa: E402


def snap(host: float, server: float, mpirun: float, ranks: list[float]) -> dict:
    return {"host_busy_s": host, "server": {"pid": 10, "cpu_s": server}, "mpirun": {"pid": 11, "cpu_s": mpirun},
            "ranks": [{"pid": 20 + i, "cpu_s": c} for i, c in enumerate(ranks)]}


def test_host_busy_counts_this_process_busy_time():
    h0, c0 = loadtest.host_busy_s(), time.process_time()
    while time.process_time() - c0 < 0.3:  # 0.3 s of this process's CPU, however loaded the host
        pass
    h1, c1 = loadtest.host_busy_s(), time.process_time()
    assert h0 is not None and h1 is not None
    assert h1 - h0 >= 0.8 * (c1 - c0) > 0.2  # the host was busy at least while this process spun (tick rounding)


def test_others_are_the_host_busy_time_less_the_services_and_the_load_tests():
    before = snap(100.0, 5.0, 1.0, [10.0, 20.0])
    after = snap(112.0, 6.0, 1.5, [14.0, 24.0])  # server 1, mpirun 0.5, ranks 4 + 4, host 12 in all
    cpu = loadtest.cpu_use(before, after, client_cpu_s=0.5, wall_s=4.0, frames=1000)
    assert cpu["total_s"] == 9.5 and cpu["host_busy_s"] == 12.0
    assert abs(cpu["others_s"] - 2.0) < 1e-9 and abs(cpu["others_cores"] - 0.5) < 1e-9
    # a host busier than its ticks say (rounding): others are never negative
    cpu = loadtest.cpu_use(before, snap(109.0, 6.0, 1.5, [14.0, 24.0]), client_cpu_s=0.5, wall_s=4.0, frames=1000)
    assert cpu["others_s"] == 0.0
    # no host figure (an old snapshot): none claimed
    cpu = loadtest.cpu_use({**before, "host_busy_s": None}, after, client_cpu_s=0.5, wall_s=4.0, frames=1000)
    assert cpu["others_s"] is None and cpu["others_cores"] is None


def test_steal_is_the_hypervisors_share_of_the_others():
    before = {**snap(100.0, 5.0, 1.0, [10.0, 20.0]), "host_steal_s": 50.0}
    after = {**snap(112.0, 6.0, 1.5, [14.0, 24.0]), "host_steal_s": 51.2}
    cpu = loadtest.cpu_use(before, after, client_cpu_s=0.5, wall_s=4.0, frames=1000)
    assert abs(cpu["steal_s"] - 1.2) < 1e-9 and abs(cpu["steal_cores"] - 0.3) < 1e-9
    assert cpu["steal_s"] <= cpu["others_s"]            # steal counts as the host's busy time, not ours
    cpu = loadtest.cpu_use(snap(100.0, 5.0, 1.0, [10.0, 20.0]), after, client_cpu_s=0.5, wall_s=4.0, frames=1000)
    assert cpu["steal_s"] is None and cpu["steal_cores"] is None  # an old snapshot: none claimed
    s0 = loadtest.host_steal_s()
    assert s0 is not None and s0 >= 0 and loadtest.host_steal_s() >= s0
