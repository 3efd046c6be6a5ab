"""The gateway app factory: ``uvicorn services.gateway.app:create_app --factory``.

Settings come from the environment (``PGG_`` prefix, :class:`GatewaySettings`)
unless passed in; the :class:`pgg.pipeline.Pipeline` is built at start-up
(lifespan) from them, or injected (tests).

When ``PGG_GRPC_PORT`` is set (and not 0) the app also serves gRPC on the same
pipeline at ``PGG_HOST:PGG_GRPC_PORT`` for as long as it runs, so the one command
Docker, compose and Kubernetes run (they all set it) serves both APIs. Left unset,
the app serves REST alone: several gateways started without it on one host (tests,
benchmarks) do not fight over the default port. ``pgg serve`` asks for gRPC with
``grpc=True`` (:func:`pgg.serve.serve_app`, default port 50051).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from pgg.pipeline import Pipeline, build_pipeline
from pgg.stages import LocalGrounding
from services.common.app import base_app
from services.common.gc_tuning import after_map_swap
from services.gateway.grpc_server import start_grpc_server
from services.gateway.inflight import InflightLimit, InflightMiddleware
from services.gateway.metrics import GatewayMetrics, TimedStore
from services.gateway.routes import ops, router
from services.gateway.settings import GatewaySettings

logger = logging.getLogger(__name__)

GRPC_GRACE_S = 1.0
"""On shutdown, in-flight gRPC calls get this long before they are cancelled."""

DESCRIPTION = """Physico-geospatial grounding: robots post windows of detections and poses,
pgg returns facts about OSM buildings/paths and persons' speeds. Errors are RFC 9457
problem+json (`field` names the offending input field). Late windows (seq not after the
last applied) get 409; a repeated window_id returns the stored result."""


def create_app(settings: GatewaySettings | None = None, *, pipeline: Pipeline | None = None,
               grpc: bool | None = None) -> FastAPI:
    """The gateway FastAPI app.

    Args:
        settings: default :class:`GatewaySettings` read from the environment now.
        pipeline: use this pipeline instead of building one (the app does not close it).
        grpc: serve gRPC on ``settings.host:settings.grpc_port`` (when the port is
            not 0) from start-up to shutdown, on the same pipeline. Default: when
            ``grpc_port`` was set explicitly (``PGG_GRPC_PORT`` or the
            ``GatewaySettings`` argument), not left at its default.
    """
    cfg = settings or GatewaySettings()
    explicit = "grpc_port" in cfg.model_fields_set
    serve_grpc = explicit if grpc is None else grpc
    serve_grpc = serve_grpc and cfg.grpc_port > 0
    metrics = GatewayMetrics()
    inflight = InflightLimit(cfg.max_inflight, on_refused=metrics.count_rejected)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        own = pipeline is None
        pipe = build_pipeline(cfg.pipeline_config()) if pipeline is None else pipeline
        pipe.store = TimedStore(pipe.store, metrics.store_seconds)
        if isinstance(pipe.grounding, LocalGrounding):
            pipe.grounding.on_batch = metrics.batch_windows.observe
            pipe.grounding.on_map_swap = after_map_swap
        app.state.pipeline = pipe
        grpc_server = None
        try:
            if serve_grpc:
                grpc_server = await start_grpc_server(pipe, cfg.grpc_port, cfg.host,
                                                      max_message_bytes=cfg.max_body_bytes,
                                                      metrics=metrics, inflight=inflight,
                                                      ready=pipe.is_ready)
                logger.info("gateway: gRPC on %s:%d", cfg.host, cfg.grpc_port)
            yield
        finally:
            if grpc_server is not None:
                await grpc_server.stop(GRPC_GRACE_S)
            if own:
                await pipe.close()

    app = base_app("gateway", "pgg gateway", cfg, description=DESCRIPTION, metrics=metrics,
                   lifespan=lifespan,
                   body_overrides={"/v1/maps": (cfg.max_map_bytes, "PGG_MAX_MAP_BYTES")})
    app.include_router(router)
    app.include_router(ops)
    # outside the body limit and the metrics: the slot is taken as the raw body ends,
    # and a refusal is answered (and timed, and counted) as any other problem
    app.add_middleware(InflightMiddleware, limit=inflight)
    app.state.inflight = inflight
    origins = cfg.cors_origin_list()
    if origins:  # outermost: problem responses (413, 422, ...) carry the headers too
        app.add_middleware(CORSMiddleware, allow_origins=origins,
                           allow_methods=["GET", "POST", "PUT", "DELETE"],
                           allow_headers=["content-type", "content-encoding", "authorization"],
                           expose_headers=["X-PGG-Duplicate", "Retry-After"], max_age=600)
    return app


__all__ = ["GatewaySettings", "create_app"]
