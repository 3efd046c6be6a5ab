"""Augmentation service settings (``PGG_`` prefix)."""

from __future__ import annotations

from pydantic import Field

from services.common.llm_settings import LlmFields
from services.common.settings import ServiceSettings


class AugmentationSettings(ServiceSettings, LlmFields):
    """Attributes: see :class:`ServiceSettings` and :class:`LlmFields`; port 8083."""

    port: int = Field(default=8083, ge=0, le=65535)
