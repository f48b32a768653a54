"""Prometheus metrics of one app (own registry, so several apps in one process stay apart)."""

from __future__ import annotations

import json
import logging
import time

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

access_log = logging.getLogger("app.api.access")

LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 0.75, 1.0, 2.0, 5.0, 10.0)


class Metrics:
    """Request counts and latencies per route, map size and localize outcomes."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "vpr_requests", "HTTP requests", ["method", "route", "status"], registry=self.registry
        )
        self.latency = Histogram(
            "vpr_request_seconds",
            "HTTP request latency",
            ["method", "route"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.localize = Counter(
            "vpr_localize", "localize answers by outcome", ["outcome"], registry=self.registry
        )
        self.map_images = Gauge("vpr_map_images", "reference photos", registry=self.registry)
        self.map_descriptors = Gauge(
            "vpr_map_descriptors", "reference descriptors", registry=self.registry
        )
        self.map_generation = Gauge("vpr_map_generation", "map generation", registry=self.registry)

    def render(self) -> bytes:
        return generate_latest(self.registry)


class RequestLogMiddleware:
    """One JSON log line and one metrics sample per HTTP request (no headers, no tokens)."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def tracking_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        finally:
            seconds = time.perf_counter() - start
            route = getattr(scope.get("route"), "path", None) or "unmatched"
            method = scope.get("method", "")
            self.metrics.requests.labels(method, route, str(status)).inc()
            self.metrics.latency.labels(method, route).observe(seconds)
            line = {
                "method": method,
                "path": scope.get("path", ""),
                "status": status,
                "ms": round(seconds * 1e3, 2),
            }
            access_log.info(json.dumps(line))
