"""Prometheus metrics of a service: request latency per route, errors by type, descriptions.

Each app owns a :class:`prometheus_client.CollectorRegistry`, so several apps
in one process (tests, embedded mode) never collide.
"""

from __future__ import annotations

import time

from fastapi import FastAPI, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Histogram
from prometheus_client.exposition import generate_latest
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from pgg.augment.rewrite import fallback_kind
from pgg.schemas import AugmentationReport

LATENCY_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.25, 0.5, 1.0,
                     2.5, 5.0)


CLIENT_CLOSED_REQUEST = 499
"""The status a request is timed under when its client closed the connection before the
body had arrived (nginx's convention; no response is sent, and it is no server error)."""

#: Buckets of ``pgg_grounding_batch_windows`` (windows grounded together).
BATCH_BUCKETS = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0)


def augmentation_counter(registry: CollectorRegistry) -> Counter:
    """``pgg_augmentations_total``: descriptions by path, why the template answered
    (``fallback``: deadline, unavailable, circuit_open, ...) and baseline source."""
    return Counter("pgg_augmentations_total",
                   "Descriptions by rewrite path, template fallback reason and baseline",
                   ["path", "fallback", "baseline"], registry=registry)


def count_augmentation(counter: Counter, report: AugmentationReport) -> None:
    """One description in ``counter`` (:func:`augmentation_counter`)."""
    counter.labels(report.path, fallback_kind(report.path, report.reason),
                   report.baseline).inc()


def batch_histogram(registry: CollectorRegistry) -> Histogram:
    """``pgg_grounding_batch_windows``: how many windows each grounding batch held."""
    return Histogram("pgg_grounding_batch_windows", "Windows grounded together per batch",
                     buckets=BATCH_BUCKETS, registry=registry)


class ServiceMetrics:
    """The metrics every service exports (``pgg_http_*``, ``pgg_errors_total``)."""

    def __init__(self, service: str, registry: CollectorRegistry | None = None) -> None:
        self.service = service
        self.registry = registry or CollectorRegistry()
        self.request_seconds = Histogram(
            "pgg_http_request_duration_seconds", "HTTP request latency by route template (s)",
            ["service", "method", "route", "status"], buckets=LATENCY_BUCKETS_S,
            registry=self.registry)
        self.errors = Counter("pgg_errors_total", "Problem responses by problem type",
                              ["service", "type"], registry=self.registry)

    def count_error(self, slug: str) -> None:
        self.errors.labels(self.service, slug).inc()

    def exposition(self) -> Response:
        return Response(generate_latest(self.registry), media_type=CONTENT_TYPE_LATEST)


class MetricsMiddleware:
    """Observe each HTTP request's latency under its route template (pure ASGI).

    A request whose client left mid-upload (starlette's ``ClientDisconnect``) is
    timed under status :data:`CLIENT_CLOSED_REQUEST` (499), an exception no handler
    took under 500.
    """

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        except ClientDisconnect:
            status = CLIENT_CLOSED_REQUEST
            raise
        finally:
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            self.metrics.request_seconds.labels(self.metrics.service, scope["method"], template,
                                                str(status)).observe(time.perf_counter() - t0)


def install_metrics(app: FastAPI, metrics: ServiceMetrics) -> None:
    """Add the middleware and ``GET /metrics`` (Prometheus text format)."""
    app.add_middleware(MetricsMiddleware, metrics=metrics)

    @app.get("/metrics", include_in_schema=True, tags=["ops"],
             response_class=Response, summary="Prometheus metrics")
    async def metrics_endpoint() -> Response:
        return metrics.exposition()
