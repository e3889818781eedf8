"""Prometheus metrics of the gateway: requests, latency, stream lag and per-stage latency.

Stage latency is filled by the workers' commit script (a histogram hash per stage in Redis),
so one scrape of the gateway shows every replica's stage times together.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import HistogramMetricFamily, Metric
from prometheus_client.registry import Collector

from gateway.store import AsyncJobStore


class _StageHistograms(Collector):
    def __init__(self) -> None:
        self.snapshot: dict[str, tuple[list[tuple[str, float]], float, float]] = {}

    def collect(self) -> Iterable[Metric]:
        fam = HistogramMetricFamily("favor_stage_seconds", "stage run time, all replicas", labels=["stage"])
        for stage, (buckets, _count, total) in self.snapshot.items():
            fam.add_metric([stage], buckets, total)
        yield fam


class GatewayMetrics:
    def __init__(self, stages: Sequence[str]) -> None:
        self.registry = CollectorRegistry()
        self.stages = list(stages)
        self.requests = Counter(
            "favor_http_requests", "HTTP requests", ["method", "route", "status"], registry=self.registry
        )
        self.latency = Histogram(
            "favor_http_request_seconds", "HTTP request latency", ["method", "route"], registry=self.registry
        )
        self.jobs = Counter("favor_jobs_created", "jobs accepted", registry=self.registry)
        self.lag = Gauge(
            "favor_stream_lag", "entries not yet delivered to the stage's group", ["stage"], registry=self.registry
        )
        self.pending = Gauge(
            "favor_stream_pending", "entries delivered, not yet acknowledged", ["stage"], registry=self.registry
        )
        self._stage = _StageHistograms()
        self.registry.register(self._stage)
        self._children: dict[tuple[str, str, int], tuple[Any, Any]] = {}

    def observe(self, method: str, route: str, status: int, seconds: float) -> None:
        # the labelled children, looked up once per label set (labels() takes a lock and builds
        # the label tuple on every call); routes are templates, so the sets are few
        key = (method, route, status)
        children = self._children.get(key)
        if children is None:
            children = self._children[key] = (
                self.requests.labels(method, route, str(status)),
                self.latency.labels(method, route),
            )
        children[0].inc()
        children[1].observe(seconds)

    async def render(self, store: AsyncJobStore) -> bytes:
        snap: dict[str, Any] = {}
        for stage in self.stages:
            lag, pending = await store.stream_stats(stage)
            self.lag.labels(stage).set(lag)
            self.pending.labels(stage).set(pending)
            snap[stage] = await store.stage_histogram(stage)
        self._stage.snapshot = snap
        return generate_latest(self.registry)


class ObserveRequests:
    """Request count and latency per route (a plain ASGI middleware: Starlette's
    ``BaseHTTPMiddleware`` costs a task and a memory stream per request, and per streamed chunk)."""

    def __init__(self, app: Any, metrics: GatewayMetrics) -> None:
        self.app, self.metrics = app, metrics

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def observe_send(message: Any) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, observe_send)
        finally:
            route = scope.get("route")
            self.metrics.observe(
                scope["method"], getattr(route, "path", "unmatched"), status, time.perf_counter() - started
            )
