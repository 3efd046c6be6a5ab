"""The gateway app factory: ``uvicorn services.gateway.app:create_app --factory``.

Settings come from the environment (``PGG_`` prefix, :class:`GatewaySettings`)
unless passed in; the :class:`pgg.pipeline.Pipeline` is built at start-up
(lifespan) from them, or injected (tests, ``pgg serve``).
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager

from fastapi import FastAPI

from pgg.pipeline import Pipeline, build_pipeline
from services.common.app import base_app
from services.gateway.metrics import GatewayMetrics, TimedStore
from services.gateway.routes import ops, router
from services.gateway.settings import GatewaySettings

OnStart = Callable[[Pipeline], Awaitable[Callable[[], Awaitable[None]] | None]]
"""Start-up hook (e.g. start gRPC on the same pipeline); may return a stop coroutine."""

DESCRIPTION = """Physico-geospatial grounding: robots post windows of detections and poses,
pgg returns facts about OSM buildings/paths and persons' speeds. Errors are RFC 9457
problem+json (`field` names the offending input field). Late windows (seq not after the
last applied) get 409; a repeated window_id returns the stored result."""


def create_app(settings: GatewaySettings | None = None, *, pipeline: Pipeline | None = None,
               on_start: OnStart | None = None) -> FastAPI:
    """The gateway FastAPI app.

    Args:
        settings: default :class:`GatewaySettings` read from the environment now.
        pipeline: use this pipeline instead of building one (the app does not close it).
        on_start: awaited with the pipeline once it is ready.
    """
    cfg = settings or GatewaySettings()
    metrics = GatewayMetrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        own = pipeline is None
        pipe = build_pipeline(cfg.pipeline_config()) if pipeline is None else pipeline
        pipe.store = TimedStore(pipe.store, metrics.store_seconds)
        app.state.pipeline = pipe
        stop = await on_start(pipe) if on_start is not None else None
        try:
            yield
        finally:
            if stop is not None:
                await stop()
            if own:
                await pipe.close()

    app = base_app("gateway", "pgg gateway", cfg, description=DESCRIPTION, metrics=metrics,
                   lifespan=lifespan,
                   body_overrides={"/v1/maps": (cfg.max_map_bytes, "PGG_MAX_MAP_BYTES")})
    app.include_router(router)
    app.include_router(ops)
    return app


__all__ = ["GatewaySettings", "create_app"]
