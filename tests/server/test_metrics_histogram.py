# test_metrics_histogram.py: LoopHistogram (the lock-free histogram of the per-render and per-request timings)
# exposes what prometheus_client's Histogram exposes for the same observations.
from __future__ import annotations

from prometheus_client import CollectorRegistry, Histogram, generate_latest

from app.core.metrics import STAGE_BUCKETS, LoopHistogram


def samples(registry: CollectorRegistry) -> list[str]:
    return sorted(line for line in generate_latest(registry).decode().splitlines()
                  if not line.startswith("#") and "_created" not in line)


def test_same_buckets_counts_and_sums_as_a_prometheus_histogram():
    values = [0.0, 0.0004, 0.0005, 0.0005001, 0.001, 0.0123, 0.02, 1.0, 29.9, 30.0, 31.0, 1e9]
    ours, theirs = CollectorRegistry(), CollectorRegistry()
    a = LoopHistogram("x_seconds", "doc", "stage", STAGE_BUCKETS, ours)
    b = Histogram("x_seconds", "doc", ["stage"], buckets=STAGE_BUCKETS, registry=theirs)
    for n, v in enumerate(values):
        for label in ("render", "encode") if n % 2 else ("render",):
            a.observe(label, v)
            b.labels(label).observe(v)
    got, want = samples(ours), samples(theirs)
    assert got == want and len(got) == 2 * (len(STAGE_BUCKETS) + 3)
    assert 'x_seconds_bucket{le="0.0005",stage="render"} 3.0' in got  # a value equal to a bound is in its bucket
    assert 'x_seconds_bucket{le="+Inf",stage="encode"} 6.0' in got
