"""The skeleton of every pgg FastAPI app: problem+json, body limit, metrics, HEAD, /healthz."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Mapping
from contextlib import AbstractAsyncContextManager, asynccontextmanager, nullcontext
from typing import Any

from fastapi import FastAPI

from services.common.gc_tuning import tune_gc
from services.common.head import HeadAsGet
from services.common.limits import BodyLimitMiddleware
from services.common.metrics import ServiceMetrics, install_metrics
from services.common.problems import (
    UnexpectedErrors,
    add_problem_schema,
    install_problem_handlers,
)
from services.common.settings import ServiceSettings

VERSION = "0.1.0"


def base_app(service: str, title: str, settings: ServiceSettings, *,
             description: str = "", metrics: ServiceMetrics | None = None,
             lifespan: Callable[[FastAPI], AbstractAsyncContextManager[Any]] | None = None,
             body_overrides: Mapping[str, tuple[int, str]] | None = None) -> FastAPI:
    """A FastAPI app with the shared error, limit and metrics plumbing installed.

    ``app.state.settings`` and ``app.state.metrics`` hold what the routes need.
    """
    @asynccontextmanager
    async def started(app: FastAPI) -> AsyncIterator[None]:
        """The service's own lifespan, then the GC tuned for what start-up built."""
        async with lifespan(app) if lifespan is not None else nullcontext():
            tune_gc(settings.gc_threshold)
            yield

    app = FastAPI(title=title, version=VERSION, description=description, lifespan=started)
    metrics = metrics or ServiceMetrics(service)
    app.state.settings = settings
    app.state.metrics = metrics
    install_problem_handlers(app, metrics.count_error)
    app.add_middleware(HeadAsGet)  # innermost: the limit and the metrics see HEAD
    app.add_middleware(BodyLimitMiddleware, limit_bytes=settings.max_body_bytes,
                       overrides=body_overrides)
    install_metrics(app, metrics)
    app.add_middleware(UnexpectedErrors)  # outside the metrics: a crash is timed as a 500

    @app.get("/healthz", tags=["ops"], summary="Liveness: the process answers")
    async def healthz() -> dict[str, str]:
        return {"status": "ok", "service": service}

    add_problem_schema(app)
    return app
