"""The settings every pgg service has; each service subclasses it with its own fields."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field, ValidationInfo, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from pgg.errors import InvalidInput
from pgg.grounding.config import AssociationConfig
from pgg.grounding.persons import MIN_PERSON_HISTORY
from pgg.grounding.window import GroundingConfig
from pgg.osm.features import check_name_languages
from pgg.osm.isolated import MapLoadLimits
from pgg.schemas import MAX_DETECTIONS_PER_FRAME, MAX_FRAMES
from pgg.stages import WindowLimits


class ServiceSettings(BaseSettings):
    """Common settings (environment prefix ``PGG_``), built in the app factory.

    Attributes:
        host: interface to bind (``PGG_HOST``).
        port: TCP port (``PGG_PORT``).
        max_body_bytes: largest request body accepted (``PGG_MAX_BODY_BYTES``); larger -> 413.
        log_level: uvicorn log level (``PGG_LOG_LEVEL``).
        gc_threshold: first cyclic-GC threshold once started (``PGG_GC_THRESHOLD``;
            0 = the interpreter's default), see :mod:`services.common.gc_tuning`.
    """

    model_config = SettingsConfigDict(env_prefix="PGG_", extra="ignore", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(default=8080, ge=0, le=65535)
    max_body_bytes: int = Field(default=8 * 1024 * 1024, gt=0)
    log_level: str = "info"
    gc_threshold: int = Field(default=50_000, ge=0)


class PersonFields(BaseModel):
    """Mixin fields of the stages that ground (the grounding service, an embedded
    gateway): what a person track keeps and what its window facts report.

    Attributes:
        person_history_max: most observations a person track keeps before it folds
            its settled history (``PGG_PERSON_HISTORY_MAX``; 0: never fold, every
            observation is kept, the record grows 48 B each);
            :attr:`pgg.grounding.recording.GroundingConfig.person_history_max`.
        person_window_speed: ``smoothed`` or ``filter``
            (``PGG_PERSON_WINDOW_SPEED``);
            :attr:`pgg.grounding.recording.GroundingConfig.person_window_speed`.
            ``person_history_max=0`` with ``filter`` costs least CPU per window.
        name_languages: languages whose OSM names the facts give where tagged
            (``PGG_NAME_LANGUAGES``, comma-separated ``name:<code>`` codes, first
            preference first, e.g. ``en`` or ``en,de``; empty: the local ``name``);
            :attr:`pgg.grounding.recording.GroundingConfig.name_languages`.
    """

    person_history_max: int = Field(default=64, ge=0)
    person_window_speed: Literal["smoothed", "filter"] = "smoothed"
    name_languages: str = ""

    @field_validator("person_history_max")
    @classmethod
    def _history(cls, value: int) -> int:
        if 0 < value < MIN_PERSON_HISTORY:
            raise ValueError(f"must be 0 (never fold) or >= {MIN_PERSON_HISTORY}")
        return value

    @field_validator("name_languages")
    @classmethod
    def _languages(cls, value: str) -> str:
        try:
            check_name_languages(split_languages(value))
        except InvalidInput as exc:
            raise ValueError(exc.reason) from None
        return value

    @property
    def language_list(self) -> tuple[str, ...]:
        """``name_languages`` as :class:`GroundingConfig` takes it."""
        return split_languages(self.name_languages)

    @property
    def history_limit(self) -> int | None:
        """``person_history_max`` as :class:`GroundingConfig` takes it (None: never fold)."""
        return self.person_history_max or None

    def grounding_config(self, association: AssociationConfig) -> GroundingConfig:
        """A :class:`GroundingConfig` of ``association`` with these person fields."""
        return GroundingConfig(association=association, person_history_max=self.history_limit,
                               person_window_speed=self.person_window_speed,
                               name_languages=self.language_list)


class MapLoadFields(BaseModel):
    """Mixin fields of the stages that load maps (the grounding service, an embedded
    gateway): the bounds of loading a replacement map (``PUT /v1/maps``, the fleet's
    map) in its child process; see :class:`pgg.osm.isolated.MapLoadLimits`.

    Attributes:
        map_load_timeout_s: the loader is killed after this long (s;
            ``PGG_MAP_LOAD_TIMEOUT_S``); 422 at ``map``.
        map_load_max_memory_bytes: the loader's data limit (``RLIMIT_DATA``;
            ``PGG_MAP_LOAD_MAX_MEMORY_BYTES``, 0: none); 422 at ``map`` past it.
        max_map_decompressed_bytes: the most OSM XML an ``osm.gz``/``osm.bz2`` upload
            may inflate to (``PGG_MAX_MAP_DECOMPRESSED_BYTES``; the upload itself is
            bounded by ``PGG_MAX_MAP_BYTES``); 422 at ``map`` past it.
    """

    map_load_timeout_s: float = Field(default=300.0, gt=0)
    map_load_max_memory_bytes: int = Field(default=4 * 1024**3, ge=0)
    max_map_decompressed_bytes: int = Field(default=1024**3, gt=0)

    def map_load_limits(self) -> MapLoadLimits:
        """The limits :class:`pgg.stages.LocalGrounding` takes."""
        return MapLoadLimits(timeout_s=self.map_load_timeout_s,
                             max_memory_bytes=self.map_load_max_memory_bytes,
                             max_inflated_bytes=self.max_map_decompressed_bytes)


def split_languages(value: str) -> tuple[str, ...]:
    """``"en, de"`` -> ``("en", "de")``."""
    return tuple(part.strip() for part in value.split(",") if part.strip())


class WindowLimitFields(BaseModel):
    """Mixin fields of the services that take windows from clients (the gateway; the
    perception stage, whose images cost the most): per-window limits, 422 over them
    naming the setting (:func:`pgg.stages.check_limits`).

    Attributes:
        max_frames, max_detections_per_frame: ``PGG_MAX_FRAMES``,
            ``PGG_MAX_DETECTIONS_PER_FRAME``; they may lower the window schema's caps
            (2000, 1000: :data:`pgg.schemas.MAX_FRAMES`), not raise them: above a cap
            the settings fail at start-up.
        max_image_px: ``camera`` width x height (``PGG_MAX_IMAGE_PX``).
        max_image_bytes: one encoded image (``PGG_MAX_IMAGE_BYTES``).
        max_images_per_window: camera and depth images of a window
            (``PGG_MAX_IMAGES_PER_WINDOW``).
        max_lidar_points: points of one frame's scan (``PGG_MAX_LIDAR_POINTS``).
    """

    max_frames: int = Field(default=MAX_FRAMES, gt=0)
    max_detections_per_frame: int = Field(default=MAX_DETECTIONS_PER_FRAME, gt=0)
    max_image_px: int = Field(default=50_000_000, gt=0)
    max_image_bytes: int = Field(default=16 * 1024 * 1024, gt=0)
    max_images_per_window: int = Field(default=200, gt=0)
    max_lidar_points: int = Field(default=500_000, gt=0)

    @field_validator("max_frames", "max_detections_per_frame")
    @classmethod
    def _within_the_schema(cls, value: int, info: ValidationInfo) -> int:
        cap, what = {"max_frames": (MAX_FRAMES, "frames per window"),
                     "max_detections_per_frame": (MAX_DETECTIONS_PER_FRAME,
                                                  "detections per frame")}[str(info.field_name)]
        if value > cap:
            raise ValueError(f"PGG_{str(info.field_name).upper()}={value} is above the window "
                             f"schema's cap of {cap} {what}, which refuses a longer list "
                             f"whatever the setting: set at most {cap}")
        return value

    def window_limits(self) -> WindowLimits:
        """The limits as :func:`pgg.stages.check_limits` takes them."""
        return WindowLimits(self.max_frames, self.max_detections_per_frame, self.max_image_px,
                            self.max_image_bytes, self.max_images_per_window,
                            self.max_lidar_points)
