"""Augmentation service settings (``PGG_`` prefix)."""

from __future__ import annotations

from pydantic import Field

from services.common.settings import ServiceSettings


class AugmentationSettings(ServiceSettings):
    """Attributes: see :class:`ServiceSettings`; the default port is 8083."""

    port: int = Field(default=8083, ge=0, le=65535)
