"""The augmentation stage service: ``uvicorn services.augmentation.app:create_app --factory``.

With ``PGG_LLM_URL`` set it rewrites through the checked LLM path (repair, then
the complete template as fallback); without, with the template. With
``PGG_VLM_URL`` set, a window without a description gets a VLM baseline first.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, FastAPI, Response

from pgg.pipeline import AugmentRequest, AugmentResponse, LocalAugmentation
from services.augmentation.settings import AugmentationSettings
from services.common.app import base_app
from services.common.body import json_body, json_body_openapi, json_response
from services.common.metrics import augmentation_counter, count_augmentation
from services.common.problems import problem_responses


def create_app(settings: AugmentationSettings | None = None) -> FastAPI:
    """The augmentation service."""
    cfg = settings or AugmentationSettings()
    app = base_app("augmentation", "pgg augmentation stage", cfg)
    stage = LocalAugmentation(cfg.llm_settings(), cfg.augment_settings(), vlm=cfg.vlm_settings())
    augmentations = augmentation_counter(app.state.metrics.registry)

    @app.post("/v1/augment", response_model=AugmentResponse, tags=["augmentation"],
              responses=problem_responses(413, 415, 422),
              openapi_extra=json_body_openapi(AugmentRequest))
    async def augment(req: Annotated[AugmentRequest, Depends(json_body(AugmentRequest))],
                      ) -> Response:
        done = await stage.augment(req.window, req.facts, req.counts)
        count_augmentation(augmentations, done.report)
        return json_response(done)

    return app
