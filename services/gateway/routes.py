"""Gateway REST routes (``/v1``): thin — parse, call the :class:`Pipeline`, return.

Recordings are addressed as ``/v1/recordings/{robot_id}/{recording_id}`` (the
state store keys them by both ids). Ids used in a URL must not contain ``/`` nor be
``.`` or ``..`` (:class:`pgg.state.RecordingKey` checks them).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request, Response
from pydantic import BaseModel

from pgg.errors import PggError, UpstreamUnavailable
from pgg.pipeline import MAP_FORMATS, FinalizeResult, MapInfo, Pipeline, TracksResult, recording_key
from pgg.schemas import GroundedResult, Window
from services.common.body import json_body, json_body_openapi
from services.common.problems import problem_responses
from services.gateway.metrics import GatewayMetrics


async def get_pipeline(request: Request) -> Pipeline:
    pipeline: Pipeline = request.app.state.pipeline
    return pipeline


async def get_metrics(request: Request) -> GatewayMetrics:
    metrics: GatewayMetrics = request.app.state.metrics
    return metrics


PipelineDep = Annotated[Pipeline, Depends(get_pipeline)]
MetricsDep = Annotated[GatewayMetrics, Depends(get_metrics)]

router = APIRouter(prefix="/v1")
ops = APIRouter(tags=["ops"])


class EraseResult(BaseModel):
    """What ``DELETE /v1/recordings/...`` removed."""

    robot_id: str
    recording_id: str
    deleted_keys: int


class Readiness(BaseModel):
    status: str
    checks: dict[str, str]


WindowBody = Annotated[Window, Depends(json_body(Window))]


@router.post("/windows", response_model=GroundedResult, tags=["windows"],
             summary="Ground one window (exactly once by window_id)",
             responses=problem_responses(409, 413, 415, 422, 503, shed=True),
             openapi_extra=json_body_openapi(Window))
async def post_window(window: WindowBody, pipeline: PipelineDep, metrics: MetricsDep,
                      ) -> Response:
    """Fold the window into its recording's state and return the grounded facts.

    A repeated ``window_id`` returns the stored result unchanged (header
    ``X-PGG-Duplicate: true``); a window whose ``seq`` is not after the last
    applied one is rejected with 409; gaps in ``seq`` are allowed.
    """
    try:
        done = await pipeline.submit(window)
    except PggError as exc:
        metrics.count_rejected(exc)
        raise
    metrics.count_window(done)
    return Response(done.body, media_type="application/json",
                    headers={"X-PGG-Duplicate": "true" if done.duplicate else "false"})


@router.post("/recordings/{robot_id}/{recording_id}/finalize", response_model=FinalizeResult,
             tags=["recordings"], summary="RTS-smoothed speeds and final OSM matches",
             responses=problem_responses(404, 422, 503))
async def finalize_recording(robot_id: str, recording_id: str,
                             pipeline: PipelineDep) -> FinalizeResult:
    """Smooth every person track over the whole recording and report the final matches.

    The recording then expires after ``PGG_FINISHED_TTL_S``.
    """
    return await pipeline.finalize(recording_key(robot_id, recording_id))


@router.get("/recordings/{robot_id}/{recording_id}/tracks", response_model=TracksResult,
            tags=["recordings"], summary="Current fact of every stored track",
            responses=problem_responses(404, 422, 503))
async def get_tracks(robot_id: str, recording_id: str, pipeline: PipelineDep) -> TracksResult:
    return await pipeline.tracks(recording_key(robot_id, recording_id))


@router.delete("/recordings/{robot_id}/{recording_id}", response_model=EraseResult,
               tags=["recordings"], summary="Erase a recording (persons' data is personal data)",
               responses=problem_responses(404, 422, 503))
async def erase_recording(robot_id: str, recording_id: str, pipeline: PipelineDep) -> EraseResult:
    n = await pipeline.erase(recording_key(robot_id, recording_id))
    return EraseResult(robot_id=robot_id, recording_id=recording_id, deleted_keys=n)


@router.get("/maps", response_model=MapInfo, tags=["maps"], summary="The current OSM extract",
            responses=problem_responses(503))
async def get_map(pipeline: PipelineDep) -> MapInfo:
    return await pipeline.map_info()


_MAP_BODY = {"requestBody": {"required": True, "description": "the OSM extract file",
                             "content": {"application/octet-stream": {
                                 "schema": {"type": "string", "format": "binary"}}}}}


@router.put("/maps", response_model=MapInfo, tags=["maps"],
            summary="Replace the OSM extract (atomically; a bad file keeps the old map)",
            responses=problem_responses(413, 415, 422, 503), openapi_extra=_MAP_BODY)
async def put_map(request: Request, pipeline: PipelineDep,
                  format: Annotated[str, Query(description="file format: " + ", ".join(
                      MAP_FORMATS), examples=["osm.gz"])]) -> MapInfo:
    """Upload a ``.osm``/``.osm.gz``/``.pbf``/``.geojson`` file as the body.

    It is validated with :func:`pgg.osm.load_map` and swapped in only if it loads;
    body size is bounded by ``PGG_MAX_MAP_BYTES``, the OSM XML a gzip/bz2 file
    inflates to by ``PGG_MAX_MAP_DECOMPRESSED_BYTES``. The file is parsed in a child
    process (windows are served on the old map meanwhile), bounded by
    ``PGG_MAP_LOAD_TIMEOUT_S`` and ``PGG_MAP_LOAD_MAX_MEMORY_BYTES``; over a limit,
    or a file the loader crashes on, is 422 at ``map``. With a remote grounding stage
    the upload is forwarded to it; with Redis the map is then published as the
    fleet's, and every grounding replica follows it within ``PGG_MAP_CHECK_S``
    (:mod:`pgg.state.maps`).
    """
    return await pipeline.replace_map(await request.body(), format)


@ops.get("/readyz", response_model=Readiness, summary="Readiness: store and stages answer",
         responses=problem_responses(503))
async def readyz(pipeline: PipelineDep) -> Readiness:
    checks = await pipeline.readiness()
    failed = {k: v for k, v in checks.items() if not v.startswith("ok")}
    if failed:
        raise UpstreamUnavailable("not ready: " + "; ".join(f"{k}: {v}"
                                                            for k, v in failed.items()))
    return Readiness(status="ready", checks=checks)
