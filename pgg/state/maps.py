"""The fleet's map: which OSM extract every grounding replica must hold, and its file.

A map replaced through the API (``PUT /v1/maps``) reaches one grounding stage;
the others (more grounding replicas, more gateways with in-process grounding,
replicas started later by an autoscaler) learn of it here. The registry holds
the current map's identity (the SHA-256 of its file) and the file itself; a
stage asked to ground on a map it does not hold fetches the file and loads it
(:class:`pgg.stages.LocalGrounding`). Without a registry (the in-memory
embedded mode: one process) there is nothing to share.

Keys (Redis): ``pgg:maps:current`` = the current SHA-256 (hex);
``pgg:maps:file:<sha256>`` = a hash with ``format`` and ``data``. A superseded
file expires a day after it was replaced, so a replica still fetching it
finishes.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Protocol

import redis.asyncio as aioredis
from redis.asyncio.retry import Retry
from redis.backoff import NoBackoff

from pgg.state.redis_store import translate_errors

CURRENT_KEY = "pgg:maps:current"
FILE_KEY = "pgg:maps:file:{sha256}"
SUPERSEDED_TTL_S = 86400


def map_sha256(data: bytes) -> str:
    """The identity of a map file: SHA-256 of its bytes, hex."""
    return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class MapFile:
    """A stored map file: its bytes and format (a key of :data:`pgg.stages.MAP_FORMATS`)."""

    data: bytes
    format: str


class MapRegistry(Protocol):
    """Where the fleet's current map is published and fetched."""

    async def publish(self, data: bytes, fmt: str) -> str:
        """Store the file and make it current; returns its SHA-256."""
        ...

    async def current(self) -> str | None:
        """SHA-256 of the current map; None before any map was published."""
        ...

    async def fetch(self, sha256: str) -> MapFile | None:
        """The file of ``sha256``; None when it is not stored (or expired)."""
        ...

    async def close(self) -> None: ...


class MemoryMapRegistry:
    """A :class:`MapRegistry` in this process (tests; several stages in one process)."""

    def __init__(self) -> None:
        self._files: dict[str, MapFile] = {}
        self._current: str | None = None

    async def publish(self, data: bytes, fmt: str) -> str:
        sha = map_sha256(data)
        self._files[sha] = MapFile(data, fmt)
        self._current = sha
        return sha

    async def current(self) -> str | None:
        return self._current

    async def fetch(self, sha256: str) -> MapFile | None:
        return self._files.get(sha256)

    async def close(self) -> None:
        return None


class RedisMapRegistry:
    """A :class:`MapRegistry` on Redis (the state store's server, its own keys).

    Args:
        url: ``redis://host:port/db`` (``rediss://``, ``unix://`` too).
        socket_timeout_s: per-command timeout (s); a map file of tens of MB takes
            a fraction of a second on a LAN.
    """

    def __init__(self, url: str, *, socket_timeout_s: float = 10.0) -> None:
        self._redis: aioredis.Redis = aioredis.Redis.from_url(
            url, socket_timeout=socket_timeout_s, socket_connect_timeout=2.0,
            retry=Retry(NoBackoff(), 1), decode_responses=False)

    async def publish(self, data: bytes, fmt: str) -> str:
        """HSET the file, then SET current (GET the old one and let it expire)."""
        sha = map_sha256(data)
        with translate_errors("publish", "map registry"):
            await self._redis.hset(FILE_KEY.format(sha256=sha),
                                   mapping={"format": fmt.encode(), "data": data})
            await self._redis.persist(FILE_KEY.format(sha256=sha))
            old: Any = await self._redis.set(CURRENT_KEY, sha.encode(), get=True)
            if old is not None and bytes(old).decode() != sha:
                await self._redis.expire(FILE_KEY.format(sha256=bytes(old).decode()),
                                         SUPERSEDED_TTL_S)
        return sha

    async def current(self) -> str | None:
        with translate_errors("read current", "map registry"):
            value: Any = await self._redis.get(CURRENT_KEY)
        return None if value is None else bytes(value).decode()

    async def fetch(self, sha256: str) -> MapFile | None:
        with translate_errors("fetch", "map registry"):
            fields: dict[Any, Any] = await self._redis.hgetall(  # type: ignore[misc]
                FILE_KEY.format(sha256=sha256))
        if not fields or b"data" not in fields or b"format" not in fields:
            return None
        return MapFile(bytes(fields[b"data"]), bytes(fields[b"format"]).decode())

    async def close(self) -> None:
        await self._redis.aclose()


def registry_from_url(url: str | None) -> MapRegistry | None:
    """The registry beside the state store named by ``url``; None for the in-memory
    store (one process: nothing to share)."""
    if not url or url == "memory://":
        return None
    return RedisMapRegistry(url)
