"""Perception service settings (``PGG_`` prefix)."""

from __future__ import annotations

from pydantic import Field

from services.common.settings import ServiceSettings


class PerceptionSettings(ServiceSettings):
    """Attributes: see :class:`ServiceSettings`; the default port is 8082."""

    port: int = Field(default=8082, ge=0, le=65535)
