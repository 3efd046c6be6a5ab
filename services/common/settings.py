"""The settings every pgg service has; each service subclasses it with its own fields."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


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
