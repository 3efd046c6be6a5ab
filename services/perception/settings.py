"""Perception service settings (``PGG_`` prefix)."""

from __future__ import annotations

from pydantic import Field

from pgg.perception.hog import HogConfig
from pgg.perception.models import ModelSet
from pgg.perception.stage import PerceptionConfig
from services.common.settings import ServiceSettings, WindowLimitFields


class PerceptionSettings(ServiceSettings, WindowLimitFields):
    """Attributes: see :class:`ServiceSettings`; the default port is 8082.

    ``model_dir`` (``PGG_MODEL_DIR``), ``models``, ``hog_max_width_px``, ``hog_upscale``,
    ``body_height_m`` and ``perception_workers`` as for the gateway's in-process perception;
    the window limits (:class:`services.common.settings.WindowLimitFields`) as the
    gateway's: a client that calls this service directly meets them too.
    """

    port: int = Field(default=8082, ge=0, le=65535)
    model_dir: str | None = None
    models: str = "detector,segmenter,stereo,reid"
    hog_max_width_px: int = Field(default=1280, ge=64)
    hog_upscale: float = Field(default=1.0, ge=1.0, le=4.0)
    perception_workers: int = Field(default=2, ge=1, le=64)
    body_height_m: float = Field(default=0.0, ge=-10.0, le=100.0)

    def perception_config(self) -> PerceptionConfig:
        """The stage's parameters."""
        return PerceptionConfig(hog=HogConfig(max_width_px=self.hog_max_width_px,
                                              upscale=self.hog_upscale),
                                body_height_m=self.body_height_m,
                                workers=self.perception_workers)

    def model_set(self) -> ModelSet | None:
        """The configured models (start-up fails naming a missing or wrong file)."""
        names = [n.strip() for n in self.models.split(",") if n.strip()]
        return ModelSet.load(self.model_dir, names=names) if self.model_dir else None
