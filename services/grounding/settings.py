"""Grounding service settings (``PGG_`` prefix)."""

from __future__ import annotations

from pydantic import Field

from pgg.osm.load import BUNDLED_MAP
from services.common.settings import MapLoadFields, PersonFields, ServiceSettings


class GroundingSettings(ServiceSettings, PersonFields, MapLoadFields):
    """Attributes:
        map: OSM extract loaded at start-up (``PGG_MAP``).
        redis_url: the fleet's map registry (``PGG_REDIS_URL``, the gateway's Redis):
            a map replaced through the gateway is fetched from there by every
            replica (:mod:`pgg.state.maps`). Unset: this replica keeps its start-up
            map, and a window naming another map is 503.
        max_map_bytes: largest ``PUT /v1/maps`` upload (``PGG_MAX_MAP_BYTES``).
        map_load_timeout_s, map_load_max_memory_bytes, max_map_decompressed_bytes: the
            bounds of loading a replacement map (``PGG_MAP_LOAD_TIMEOUT_S``, ...), see
            :class:`services.common.settings.MapLoadFields`.
        max_batch: most concurrent windows grounded together (``PGG_MAX_BATCH``;
            1: one at a time; see :class:`pgg.stages.LocalGrounding`).
        person_history_max, person_window_speed, name_languages: see
            :class:`services.common.settings.PersonFields`.
    """

    port: int = Field(default=8081, ge=0, le=65535)
    max_body_bytes: int = Field(default=32 * 1024 * 1024, gt=0)
    map: str = str(BUNDLED_MAP)
    redis_url: str | None = None
    max_map_bytes: int = Field(default=256 * 1024 * 1024, gt=0)
    max_batch: int = Field(default=32, ge=1, le=1024)
