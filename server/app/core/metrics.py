# metrics.py: the Prometheus metrics of one app instance (its own registry, so tests can build many apps).
from __future__ import annotations

from bisect import bisect_left
from typing import Any, Iterator

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.metrics_core import HistogramMetricFamily
from prometheus_client.utils import floatToGoString

# Pool timings_ms keys (proto/schema/reply.json): rank 1..P-1 joining late, classification,
# view factorization and partition, then the render stages and the pool's total.
STAGES = ("start_lag", "classify", "plan", "repartition", "render", "warp", "composite", "encode", "total")
STAGE_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0)  # seconds


class LoopHistogram:
    """A histogram with one label, observed on the event loop only (one thread), so without locks: prometheus_client's
    Histogram takes a lock for its sum and one for the bucket on every observe, and a render records eleven of them
    (half the server's own bookkeeping per request in a profile). GET /metrics shows it as a Histogram with the same
    name, label and buckets would be shown (_bucket, _count, _sum)."""

    def __init__(self, name: str, documentation: str, label: str, buckets: tuple[float, ...],
                 registry: CollectorRegistry) -> None:
        self.name = name
        self.documentation = documentation
        self.label = label
        self.bounds = tuple(float(b) for b in buckets)
        self._le = [floatToGoString(b) for b in self.bounds] + ["+Inf"]
        self._series: dict[str, list] = {}  # label value -> a count per bucket (the last +Inf), then the sum
        registry.register(self)

    def observe(self, label: str, value: float) -> None:
        counts = self._series.get(label)
        if counts is None:
            counts = self._series[label] = [0] * len(self._le) + [0.0]
        counts[bisect_left(self.bounds, value)] += 1  # the first bucket whose upper bound is >= value ("le")
        counts[-1] += value

    def collect(self) -> Iterator[HistogramMetricFamily]:
        family = HistogramMetricFamily(self.name, self.documentation, labels=[self.label])
        for label, counts in list(self._series.items()):
            running, buckets = 0, []
            for le, n in zip(self._le, counts):
                running += n
                buckets.append((le, running))
            family.add_metric([label], buckets, counts[-1])
        yield family

    def describe(self) -> list[HistogramMetricFamily]:
        return [HistogramMetricFamily(self.name, self.documentation, labels=[self.label])]


class Metrics:
    """Every counter, gauge and histogram the server exports at GET /metrics."""

    def __init__(self) -> None:
        r = self.registry = CollectorRegistry()
        self.requests = Counter("shearwater_http_requests", "HTTP requests by route and status", ["route", "method", "status"], registry=r)
        self.request_latency = LoopHistogram("shearwater_http_request_duration_seconds", "HTTP request latency by route",
                                             "route", STAGE_BUCKETS, r)
        self.renders = Counter("shearwater_renders", "frames rendered by source (http, ws) and quality", ["source", "quality"], registry=r)
        self.stage_latency = LoopHistogram("shearwater_render_stage_duration_seconds",
                                           "per-stage render time as the pool reports it (max over ranks; encode on rank "
                                           "0), plus queue (waiting behind other requests) and round_trip (server side)",
                                           "stage", STAGE_BUCKETS, r)
        self.repartitions = Counter("shearwater_repartitions", "renders for which the pool repartitioned the volume", registry=r)
        self.bytes_moved = Counter("shearwater_repartition_bytes", "bytes moved between ranks by repartitioning", registry=r)
        self.errors = Counter("shearwater_errors", "failed requests by error code", ["code"], registry=r)
        self.queue_depth = Gauge("shearwater_pool_queue_depth", "requests outstanding at the pool", registry=r)
        self.pool_up = Gauge("shearwater_pool_up", "1 when the pool answers, else 0", registry=r)
        self.pool_ranks = Gauge("shearwater_pool_ranks", "MPI ranks of the running pool", registry=r)
        self.pool_restarts = Counter("shearwater_pool_restarts", "pool restarts by reason", ["reason"], registry=r)
        self.heartbeat_latency = Histogram("shearwater_pool_heartbeat_seconds", "ping round trip", buckets=STAGE_BUCKETS, registry=r)
        self.ws_clients = Gauge("shearwater_ws_clients", "open WebSocket viewers", registry=r)
        self.ws_coalesced = Counter("shearwater_ws_coalesced_updates", "view updates replaced by a newer one before rendering", registry=r)
        self.uploads = Counter("shearwater_uploads", "data set uploads by result", ["result"], registry=r)
        self._children: dict[tuple, Any] = {}

    def child(self, metric: Any, *labels: str) -> Any:
        """metric.labels(*labels), remembered: labels() validates and locks on every call, and a render
        records several labelled values. A child is made on first use, as before, so /metrics lists the same."""
        key = (id(metric), labels)
        found = self._children.get(key)
        if found is None:
            found = self._children[key] = metric.labels(*labels)
        return found

    def observe_render(self, source: str, quality: str, header: dict, queue_ms: float, round_trip_ms: float) -> None:
        """Records one successful render reply."""
        self.child(self.renders, source, quality).inc()
        timings = header.get("timings_ms") or {}
        observe = self.stage_latency.observe
        for stage in STAGES:
            value = timings.get(stage)
            if isinstance(value, (int, float)) and value >= 0:
                observe(stage, value / 1000.0)
        observe("queue", queue_ms / 1000.0)
        observe("round_trip", round_trip_ms / 1000.0)
        if header.get("repartitioned"):
            self.repartitions.inc()
        moved = header.get("bytes_moved")
        if isinstance(moved, int) and moved > 0:
            self.bytes_moved.inc(moved)

    def render_text(self) -> bytes:
        return generate_latest(self.registry)
