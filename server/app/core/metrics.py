# metrics.py: the Prometheus metrics of one app instance (its own registry, so tests can build many apps).
from __future__ import annotations

from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

# Pool timings_ms keys (proto/schema/reply.json): rank 1..P-1 joining late, classification,
# view factorization and partition, then the render stages and the pool's total.
STAGES = ("start_lag", "classify", "plan", "repartition", "render", "warp", "composite", "encode", "total")
STAGE_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0)  # seconds


class Metrics:
    """Every counter, gauge and histogram the server exports at GET /metrics."""

    def __init__(self) -> None:
        r = self.registry = CollectorRegistry()
        self.requests = Counter("shearwater_http_requests", "HTTP requests by route and status", ["route", "method", "status"], registry=r)
        self.request_latency = Histogram("shearwater_http_request_duration_seconds", "HTTP request latency by route",
                                         ["route"], buckets=STAGE_BUCKETS, registry=r)
        self.renders = Counter("shearwater_renders", "frames rendered by source (http, ws) and quality", ["source", "quality"], registry=r)
        self.stage_latency = Histogram("shearwater_render_stage_duration_seconds",
                                       "per-stage render time as the pool reports it (max over ranks; encode on rank 0), "
                                       "plus queue (waiting behind other requests) and round_trip (server side)",
                                       ["stage"], buckets=STAGE_BUCKETS, registry=r)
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
        records ten labelled values. A child is made on first use, as before, so /metrics lists the same."""
        key = (id(metric), labels)
        found = self._children.get(key)
        if found is None:
            found = self._children[key] = metric.labels(*labels)
        return found

    def observe_render(self, source: str, quality: str, header: dict, queue_ms: float, round_trip_ms: float) -> None:
        """Records one successful render reply."""
        self.child(self.renders, source, quality).inc()
        timings = header.get("timings_ms") or {}
        for stage in STAGES:
            value = timings.get(stage)
            if isinstance(value, (int, float)) and value >= 0:
                self.child(self.stage_latency, stage).observe(value / 1000.0)
        self.child(self.stage_latency, "queue").observe(queue_ms / 1000.0)
        self.child(self.stage_latency, "round_trip").observe(round_trip_ms / 1000.0)
        if header.get("repartitioned"):
            self.repartitions.inc()
        moved = header.get("bytes_moved")
        if isinstance(moved, int) and moved > 0:
            self.bytes_moved.inc(moved)

    def render_text(self) -> bytes:
        return generate_latest(self.registry)
