"""Where recording state lives between windows: protocol, in-memory and Redis stores.

Only this package talks to Redis. :func:`store_from_url` picks the implementation
from configuration; :func:`pgg.state.apply.apply_window` applies one window exactly
once with optimistic concurrency (:func:`~pgg.state.apply.apply_records` on the
stored bytes, for a compute step that only forwards them).
"""

from __future__ import annotations

from pgg.errors import InvalidInput
from pgg.state.apply import apply_records, apply_window, key_for
from pgg.state.memory import MemoryStore
from pgg.state.records import decode_state, encode_state
from pgg.state.store import (
    CommitOutcome,
    Committed,
    Duplicate,
    Late,
    RecordingKey,
    Snapshot,
    StateStore,
    VersionConflict,
)

__all__ = [
    "CommitOutcome",
    "Committed",
    "Duplicate",
    "Late",
    "MemoryStore",
    "RecordingKey",
    "Snapshot",
    "StateStore",
    "VersionConflict",
    "apply_records",
    "apply_window",
    "decode_state",
    "encode_state",
    "key_for",
    "store_from_url",
]

_REDIS_SCHEMES = ("redis://", "rediss://", "unix://")


def store_from_url(url: str | None, *, result_ttl_s: float = 3600.0,
                   recording_ttl_s: float = 7 * 86400.0) -> StateStore:
    """The store named by ``url``: None, ``""`` or ``memory://`` -> :class:`MemoryStore`.

    Raises:
        InvalidInput: naming ``redis_url`` for an unknown scheme.
    """
    if not url or url == "memory://":
        return MemoryStore(result_ttl_s=result_ttl_s, recording_ttl_s=recording_ttl_s)
    if url.startswith(_REDIS_SCHEMES):
        from pgg.state.redis_store import RedisStore  # redis only where it is asked for

        return RedisStore(url, result_ttl_s=result_ttl_s, recording_ttl_s=recording_ttl_s)
    # Name only the scheme: the rest of a Redis URL may hold a password.
    scheme = url.split("://", 1)[0] + "://" if "://" in url else "no scheme"
    raise InvalidInput("redis_url", f"expected memory:// or one of {', '.join(_REDIS_SCHEMES)}"
                                    f", got {scheme}")
