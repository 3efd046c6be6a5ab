"""Gateway settings (``PGG_`` environment prefix), built once in the app factory."""

from __future__ import annotations

import re

from pydantic import Field, field_validator

from pgg.osm.load import BUNDLED_MAP
from pgg.perception.hog import HogConfig
from pgg.perception.stage import PerceptionConfig
from pgg.pipeline import PipelineConfig
from services.common.llm_settings import LlmFields
from services.common.settings import (
    MapLoadFields,
    PersonFields,
    ServiceSettings,
    WindowLimitFields,
)

_ORIGIN = re.compile(r"(https?)://(\[[0-9a-f:.]+\]|[^\s/:?#\[\]*]+)(?::(\d{1,5}))?")
"""A browser's ``Origin``: scheme, host (an IPv6 one bracketed; no wildcard) and an
optional port, matched after :func:`_normal` lowercased it."""
_DEFAULT_PORTS = {"http": "80", "https": "443"}


def _normal(origin: str) -> str:
    """``origin`` as a browser sends it: lowercase, without its scheme's default port
    (``HTTP://Ops.LAN:80`` -> ``http://ops.lan``); ``*`` and malformed ones as given."""
    m = _ORIGIN.fullmatch(origin.lower())
    if m is None:
        return origin
    scheme, host, port = m.groups()
    return f"{scheme}://{host}" + ("" if port in (None, _DEFAULT_PORTS[scheme]) else f":{port}")


def _split(origins: str) -> list[str]:
    return [_normal(o.strip()) for o in origins.split(",") if o.strip()]


class GatewaySettings(ServiceSettings, LlmFields, PersonFields, MapLoadFields, WindowLimitFields):
    """Everything the gateway reads from its environment.

    Attributes:
        grpc_port: gRPC port of the gateway (``PGG_GRPC_PORT``; 0 = REST only). ``pgg
            serve`` uses the default 50051; ``uvicorn services.gateway.app:create_app
            --factory`` serves gRPC only when it is set (Docker, compose, k8s set it).
        redis_url: ``redis://...``; unset = in-memory store (``PGG_REDIS_URL``).
        map: OSM extract loaded at start-up by a local grounding stage (``PGG_MAP``).
        model: association model name, ``default`` or ``paper`` (``PGG_MODEL``).
        grounding_url, perception_url, augmentation_url: a stage service's base URL;
            unset = that stage runs in-process (``PGG_GROUNDING_URL`` ...).
        max_frames, max_detections_per_frame, max_image_px, max_image_bytes,
            max_images_per_window, max_lidar_points: window limits, see
            :class:`services.common.settings.WindowLimitFields`.
        model_dir: directory of the ONNX / TorchScript models (``PGG_MODEL_DIR``);
            unset = the weight-free defaults (HOG, SGBM, colour re-ID).
        models: which of them to load from ``model_dir`` (``PGG_MODELS``, comma
            separated; each one listed must be there, the others use the defaults).
        hog_max_width_px, hog_upscale: the HOG people detector's image size (see
            :class:`pgg.perception.hog.HogConfig`; raise ``hog_upscale`` for cameras
            whose people are under ~96 px tall).
        body_height_m: height of the robot's body origin above the ground, for
            the ground-plane depth of boxes without any depth.
        perception_workers: image windows the in-process perception stage works on at
            once (``PGG_PERCEPTION_WORKERS``, 2), a thread each; the others wait. Each
            holds ~280 MB at the peak of a 2448x2048 stereo pair.
        max_map_bytes: largest ``PUT /v1/maps`` upload (413 over it).
        map_load_timeout_s, map_load_max_memory_bytes, max_map_decompressed_bytes: the
            bounds of loading a replacement map in the in-process grounding
            (``PGG_MAP_LOAD_TIMEOUT_S``, ...), see
            :class:`services.common.settings.MapLoadFields`.
        cors_origins: browser origins allowed to call the API (``PGG_CORS_ORIGINS``,
            comma-separated, e.g. ``http://ops.lan:3000``; ``*``: any; empty: none,
            no CORS headers). See :func:`cors_origin_list`.
        result_ttl_s: how long a window's result answers duplicates (s).
        recording_ttl_s: an idle recording expires after this (s).
        finished_ttl_s: a finalized recording expires after this (s).
        map_check_s: with Redis, how often the fleet's current map is read from the
            map registry (s; ``PGG_MAP_CHECK_S``): a map replaced at another gateway
            reaches this one's windows within about this long.
        stage_timeout_s: timeout of each call to a remote stage (s); the augmentation
            stage gets :meth:`~services.common.llm_settings.LlmFields.augmentation_budget_s`
            more.
        max_batch: most windows the in-process grounding grounds together
            (``PGG_MAX_BATCH``; 1: one at a time; see
            :class:`pgg.stages.LocalGrounding`).
        max_inflight: most windows (REST and gRPC together) in the gateway at once
            (``PGG_MAX_INFLIGHT``); past it a REST or unary gRPC window is refused
            (503 with ``Retry-After`` / ``UNAVAILABLE``) once its body has arrived and
            before it is parsed, and a gRPC stream waits for a slot
            (:mod:`services.gateway.inflight`).
        person_history_max, person_window_speed, name_languages: of the in-process
            grounding (``PGG_PERSON_HISTORY_MAX``, ``PGG_PERSON_WINDOW_SPEED``,
            ``PGG_NAME_LANGUAGES``), see
            :class:`services.common.settings.PersonFields`; a remote grounding
            service reads its own.
    """

    port: int = Field(default=8080, ge=0, le=65535)
    grpc_port: int = Field(default=50051, ge=0, le=65535)
    redis_url: str | None = None
    map: str = str(BUNDLED_MAP)
    model: str = "default"
    grounding_url: str | None = None
    perception_url: str | None = None
    augmentation_url: str | None = None
    model_dir: str | None = None
    models: str = "detector,segmenter,stereo,reid"
    hog_max_width_px: int = Field(default=1280, ge=64)
    hog_upscale: float = Field(default=1.0, ge=1.0, le=4.0)
    perception_workers: int = Field(default=2, ge=1, le=64)
    body_height_m: float = Field(default=0.0, ge=-10.0, le=100.0)
    max_map_bytes: int = Field(default=256 * 1024 * 1024, gt=0)
    cors_origins: str = ""
    result_ttl_s: float = Field(default=600.0, gt=0)
    recording_ttl_s: float = Field(default=7 * 86400.0, gt=0)
    finished_ttl_s: float = Field(default=86400.0, gt=0)
    map_check_s: float = Field(default=1.0, ge=0)
    stage_timeout_s: float = Field(default=10.0, gt=0)
    max_batch: int = Field(default=32, ge=1, le=1024)
    max_inflight: int = Field(default=128, ge=1)

    def perception_config(self) -> PerceptionConfig:
        """The in-process perception stage's parameters."""
        return PerceptionConfig(hog=HogConfig(max_width_px=self.hog_max_width_px,
                                              upscale=self.hog_upscale),
                                body_height_m=self.body_height_m,
                                workers=self.perception_workers)

    @field_validator("cors_origins")
    @classmethod
    def _origins(cls, value: str) -> str:
        for origin in _split(value):
            if origin != "*" and not _ORIGIN.fullmatch(origin.lower()):
                raise ValueError(
                    f"{origin!r} is not a browser origin: scheme://host[:port], no path, "
                    "trailing slash or wildcard host (e.g. http://ops.lan:3000), or * for any")
        return value

    def cors_origin_list(self) -> list[str]:
        """The allowed origins (``["*"]`` for any; empty: CORS off)."""
        origins = _split(self.cors_origins)
        return ["*"] if "*" in origins else origins

    def pipeline_config(self) -> PipelineConfig:
        """The plain arguments :func:`pgg.pipeline.build_pipeline` takes."""
        return PipelineConfig(
            map_path=self.map, model=self.model, redis_url=self.redis_url or None,
            perception_url=self.perception_url or None,
            grounding_url=self.grounding_url or None,
            augmentation_url=self.augmentation_url or None,
            limits=self.window_limits(),
            model_dir=self.model_dir or None,
            model_names=tuple(n.strip() for n in self.models.split(",") if n.strip()),
            perception=self.perception_config(),
            result_ttl_s=self.result_ttl_s, recording_ttl_s=self.recording_ttl_s,
            finished_ttl_s=self.finished_ttl_s, stage_timeout_s=self.stage_timeout_s,
            map_check_s=self.map_check_s,
            max_batch=self.max_batch, llm=self.llm_settings(), vlm=self.vlm_settings(),
            augment=self.augment_settings(), augmentation_budget_s=self.augmentation_budget_s(),
            person_history_max=self.history_limit,
            person_window_speed=self.person_window_speed, name_languages=self.language_list,
            map_limits=self.map_load_limits())
