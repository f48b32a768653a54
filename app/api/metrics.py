"""Prometheus metrics of one app (own registry, so several apps in one process stay apart)."""

from __future__ import annotations

import json
import logging
import time
from urllib.parse import parse_qs

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.protocol import SCOPE_FLAG

access_log = logging.getLogger("app.api.access")

# The methods a label may name; any other (HTTP lets a client make up its own) is "other",
# so that no client can grow the metrics by inventing methods.
METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "DELETE", "PATCH", "OPTIONS"})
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
            "vpr_localize",
            "localize answers by map and outcome",
            ["map", "outcome"],
            registry=self.registry,
        )
        # labelled by the served names only (never by what a client wrote in ?map=)
        self.map_images = Gauge(
            "vpr_map_images", "reference photos", ["map"], registry=self.registry
        )
        self.map_descriptors = Gauge(
            "vpr_map_descriptors", "reference descriptors", ["map"], registry=self.registry
        )
        self.map_generation = Gauge(
            "vpr_map_generation", "map generation", ["map"], registry=self.registry
        )
        self.inflight = Gauge(
            "vpr_localize_inflight", "localize requests at work", registry=self.registry
        )
        self.queued = Gauge(
            "vpr_localize_queued", "localize requests waiting for a turn", registry=self.registry
        )
        self.rejected = Counter(
            "vpr_localize_rejected", "localize requests turned away (503)", registry=self.registry
        )
        self.read_timeouts = Counter(
            "vpr_read_timeouts",
            "requests whose headers or body missed VPR_READ_TIMEOUT_S",
            ["phase"],
            registry=self.registry,
        )
        self.clients_gone = Counter(
            "vpr_clients_gone",
            "requests whose client went away before the request was complete",
            registry=self.registry,
        )

    def render(self) -> bytes:
        return generate_latest(self.registry)


def map_of(query: bytes) -> str | None:
    """The ``map`` a query string names (its first 64 characters), None when it names none."""
    if b"map=" not in query:
        return None
    values = parse_qs(query.decode("latin-1")).get("map")
    return values[0][:64] if values else None


class RequestLogMiddleware:
    """One JSON log line and one metrics sample per HTTP request (no headers, no tokens;
    the ``map`` the query names, when it names one).

    A client that goes away before its request is complete is recorded as 499 (nginx's
    "client closed request") and one that missed the body's read deadline as 408, whatever
    the app answered into the closed connection.
    """

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500
        gone = False

        async def tracking_receive() -> Message:
            nonlocal gone
            message = await receive()
            if message["type"] == "http.disconnect":
                gone = True
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, tracking_receive, tracking_send)
        finally:
            seconds = time.perf_counter() - start
            timed_out = scope.get(SCOPE_FLAG)
            if timed_out:
                status = 408
            elif gone and status in (400, 499, 500):
                status = 499  # the body parser's error about a body that stopped coming
                self.metrics.clients_gone.inc()
            route = getattr(scope.get("route"), "path", None) or "unmatched"
            method = scope.get("method", "")
            label = method if method in METHODS else "other"
            self.metrics.requests.labels(label, route, str(status)).inc()
            self.metrics.latency.labels(label, route).observe(seconds)
            line: dict[str, object] = {
                "method": method[:16],
                "path": scope.get("path", ""),
                "status": status,
                "ms": round(seconds * 1e3, 2),
            }
            map_name = map_of(scope.get("query_string", b""))
            if map_name is not None:
                line["map"] = map_name
            if timed_out:
                line["event"] = f"{timed_out} not complete within VPR_READ_TIMEOUT_S"
            elif status == 499:
                line["event"] = "client went away before the request was complete"
            access_log.info(json.dumps(line))
