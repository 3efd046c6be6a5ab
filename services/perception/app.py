"""The perception stage service: ``uvicorn services.perception.app:create_app --factory``.

Images, depth maps and LiDAR in, detections with depth and re-ID embeddings out
(:mod:`pgg.perception.stage`); detections-only windows pass through.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, FastAPI, Response

from pgg.perception.stage import ImagePerception
from pgg.schemas import Window
from pgg.stages import check_limits
from services.common.app import base_app
from services.common.body import json_body, json_body_openapi, json_response
from services.common.problems import problem_responses
from services.perception.settings import PerceptionSettings


def create_app(settings: PerceptionSettings | None = None) -> FastAPI:
    """The perception service."""
    cfg = settings or PerceptionSettings()
    app = base_app("perception", "pgg perception stage", cfg)
    stage = ImagePerception(cfg.perception_config(), models=cfg.model_set())
    limits = cfg.window_limits()

    @app.post("/v1/perceive", response_model=Window, tags=["perception"],
              responses=problem_responses(413, 415, 422), openapi_extra=json_body_openapi(Window))
    async def perceive(window: Annotated[Window, Depends(json_body(Window))]) -> Response:
        check_limits(window, limits)
        return json_response(await stage.perceive(window))

    return app
