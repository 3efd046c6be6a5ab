"""The grounding stage service: ``uvicorn services.grounding.app:create_app --factory``.

Stateless: each request carries the window and the recording's partial state
(base64 records, :mod:`pgg.state.records`) and gets the facts and the new
records back. It holds only the map: loaded from ``PGG_MAP`` at start-up, then
the fleet's map from the registry (``PGG_REDIS_URL``) whenever a request names
another one (``map_sha256``, sent by the gateway). ``PUT /v1/maps`` here swaps
this replica's map alone; the gateway's publishes it to every replica.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from typing import Annotated

from fastapi import Depends, FastAPI, Query, Request, Response

from pgg.errors import InvalidInput
from pgg.grounding.config import config_by_name
from pgg.grounding.window import GroundingConfig
from pgg.pipeline import (
    MAP_FORMATS,
    FactsRequest,
    FactsResponse,
    GroundRequest,
    GroundResponse,
    LocalGrounding,
    MapInfo,
    records_from_wire,
    records_to_wire,
)
from pgg.stages import SHA256_PATTERN
from pgg.state.maps import registry_from_url
from pgg.state.records import CorruptRecord, decode_state
from services.common.app import base_app
from services.common.body import json_body, json_body_openapi, json_response
from services.common.gc_tuning import after_map_swap
from services.common.metrics import ServiceMetrics, batch_histogram
from services.common.problems import problem_responses
from services.grounding.settings import GroundingSettings


async def _stage(request: Request) -> LocalGrounding:
    stage: LocalGrounding = request.app.state.stage
    return stage


StageDep = Annotated[LocalGrounding, Depends(_stage)]


def create_app(settings: GroundingSettings | None = None) -> FastAPI:
    """The grounding service; the map is loaded at start-up from ``PGG_MAP``."""
    cfg = settings or GroundingSettings()
    metrics = ServiceMetrics("grounding")
    configs: dict[str, GroundingConfig] = {}

    def _config(model: str) -> GroundingConfig:
        """The grounding config of an association model, with this service's person
        settings (one per model, built once; the model name is checked by its
        request's schema)."""
        if model not in configs:
            configs[model] = cfg.grounding_config(config_by_name(model))
        return configs[model]

    batch_windows = batch_histogram(metrics.registry)

    @contextmanager
    def _caller_records() -> Iterator[None]:
        """A record the caller sent that does not decode is its bad input (422 at
        ``records.<name>``), not this service's corrupt state (a gateway's 500)."""
        try:
            yield
        except CorruptRecord as exc:
            raise InvalidInput(f"records.{exc.name}", exc.reason) from exc

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        maps = registry_from_url(cfg.redis_url)
        app.state.stage = LocalGrounding.from_path(cfg.map, max_batch=cfg.max_batch,
                                                   on_batch=batch_windows.observe, maps=maps,
                                                   map_limits=cfg.map_load_limits())
        app.state.stage.on_map_swap = after_map_swap
        try:
            yield
        finally:
            if maps is not None:
                await maps.close()

    app = base_app("grounding", "pgg grounding stage", cfg, lifespan=lifespan, metrics=metrics,
                   body_overrides={"/v1/maps": (cfg.max_map_bytes, "PGG_MAX_MAP_BYTES")})

    @app.post("/v1/ground", response_model=GroundResponse, tags=["grounding"],
              responses=problem_responses(413, 415, 422, 503),
              openapi_extra=json_body_openapi(GroundRequest))
    async def ground(req: Annotated[GroundRequest, Depends(json_body(GroundRequest))],
                     stage: StageDep) -> Response:
        with _caller_records():
            result, records = await stage.ground_records(
                req.window, records_from_wire(req.records), config=_config(req.model),
                map_sha256=req.map_sha256)
        out = GroundResponse(window_id=result.window_id, facts=result.facts,
                             counts=result.counts, skipped=result.skipped,
                             records=records_to_wire(records))
        return json_response(out)

    @app.post("/v1/facts", response_model=FactsResponse, tags=["grounding"],
              responses=problem_responses(413, 415, 422, 503),
              openapi_extra=json_body_openapi(FactsRequest))
    async def facts(req: Annotated[FactsRequest, Depends(json_body(FactsRequest))],
                    stage: StageDep) -> Response:
        with _caller_records():
            state = decode_state(records_from_wire(req.records))
        return json_response(FactsResponse(facts=await stage.facts(
            state, smoothed=req.smoothed, config=_config(req.model),
            map_sha256=req.map_sha256)))

    @app.get("/v1/maps", response_model=MapInfo, tags=["maps"],
             responses=problem_responses(422, 503))
    async def get_map(stage: StageDep, map_sha256: Annotated[str | None, Query(
            pattern=SHA256_PATTERN,
            description="the fleet's map (sent by the gateway): follow it first")] = None,
                      ) -> MapInfo:
        return await stage.map_info(map_sha256=map_sha256)

    @app.put("/v1/maps", response_model=MapInfo, tags=["maps"],
             responses=problem_responses(413, 415, 422))
    async def put_map(request: Request, stage: StageDep,
                      format: Annotated[str, Query(description=", ".join(MAP_FORMATS))],
                      ) -> MapInfo:
        return await stage.replace_map(await request.body(), format)

    return app
