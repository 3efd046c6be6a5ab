"""The state-store protocol: what the gateway needs from wherever recording state lives.

A recording's state is a set of named records (``"<label>:<track_id>"`` and
``"_meta"``, see :mod:`pgg.state.records`), each with a version that a commit bumps.
Applying a window is read -> compute -> one atomic :meth:`StateStore.commit` that
checks, in this order, that the window was not applied already (exactly once by
``window_id``), that its ``seq`` is after the last applied one, and that no record
it read changed since (optimistic concurrency); :func:`pgg.state.apply.apply_window`
drives the loop.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from pgg.errors import InvalidInput

MAX_ID_CHARS = 128
_FORBIDDEN = "{}"
_DOT_SEGMENTS = (".", "..")


def _check_id(field: str, value: str) -> None:
    if not isinstance(value, str) or not value:
        raise InvalidInput(field, "must be a non-empty string")
    if len(value) > MAX_ID_CHARS:
        raise InvalidInput(field, f"must be at most {MAX_ID_CHARS} characters, got {len(value)}")
    bad = sorted({c for c in value if c in _FORBIDDEN})
    if bad:
        raise InvalidInput(field, f"must not contain {' or '.join(map(repr, bad))} "
                                  "(reserved for the Redis Cluster hash tag)")
    if "/" in value:  # a client's %2F reaches the router as '/'
        raise InvalidInput(field, "must not contain '/': the REST routes "
                                  "/v1/recordings/{robot_id}/{recording_id} could not name "
                                  "the recording (to read, finalize or erase it)")
    if value in _DOT_SEGMENTS:  # URL clients resolve them away (RFC 3986 5.2.4)
        raise InvalidInput(field, f"must not be {value!r}: HTTP clients remove it from the "
                                  "URL path as a dot segment (fetch also %2E), so the REST "
                                  "routes /v1/recordings/{robot_id}/{recording_id} could not "
                                  "name the recording (to read, finalize or erase it)")
    bad_control = sorted({f"U+{ord(c):04X}" for c in value if unicodedata.category(c) == "Cc"})
    if bad_control:  # C0, DEL and C1 (U+0080-U+009F)
        raise InvalidInput(field, "must not contain control characters, got "
                                  + ", ".join(bad_control))


def _escape(part: str) -> str:
    # ':' separates robot from recording inside the hash tag; escaping it (and the
    # escape character) keeps ("a:b", "c") and ("a", "b:c") apart.
    return part.replace("%", "%25").replace(":", "%3A")


@dataclass(frozen=True)
class RecordingKey:
    """Which recording a piece of state belongs to.

    Attributes:
        robot_id: non-empty, at most 128 characters, no ``{``, ``}`` (the Redis
            Cluster hash tag), ``/`` (the REST paths) or control characters (Unicode
            category Cc: C0, DEL, C1), and not ``.`` or ``..`` (a URL's dot segments).
        recording_id: same rules.

    Raises:
        InvalidInput: naming ``robot_id`` or ``recording_id``.
    """

    robot_id: str
    recording_id: str

    def __post_init__(self) -> None:
        _check_id("robot_id", self.robot_id)
        _check_id("recording_id", self.recording_id)

    def prefix(self) -> str:
        """``"pgg:{<robot_id>:<recording_id>}:"``; the braces make it one Redis Cluster slot.

        ``%`` and ``:`` inside the ids are percent-escaped so that distinct keys never
        share a prefix.
        """
        return f"pgg:{{{_escape(self.robot_id)}:{_escape(self.recording_id)}}}:"


@dataclass(frozen=True)
class Snapshot:
    """What :meth:`StateStore.read` saw, atomically.

    Attributes:
        hwm_seq: highest applied ``seq`` of the recording, -1 before the first window.
        cached_result: stored result of the requested window if it was applied already.
        tracks: the requested records that exist -> their bytes.
        versions: every requested record -> its version (0 = absent).
    """

    hwm_seq: int
    cached_result: bytes | None
    tracks: dict[str, bytes]
    versions: dict[str, int]


@dataclass(frozen=True)
class Committed:
    """The commit wrote every record, the result and the new high-water mark."""


@dataclass(frozen=True)
class Duplicate:
    """The window was applied before (by this or another client); nothing was written.

    Attributes:
        result: the result stored when it was first applied.
    """

    result: bytes


@dataclass(frozen=True)
class Late:
    """The window's ``seq`` is not after the recording's high-water mark; nothing written.

    Attributes:
        hwm_seq: the recording's highest applied ``seq``.
    """

    hwm_seq: int


@dataclass(frozen=True)
class VersionConflict:
    """Records read for the commit changed meanwhile; nothing was written.

    Attributes:
        names: the records whose version differs from the expected one (sorted).
    """

    names: tuple[str, ...]


CommitOutcome = Committed | Duplicate | Late | VersionConflict


@runtime_checkable
class StateStore(Protocol):
    """Where recording state lives between windows (asyncio; in memory or Redis)."""

    async def read(self, key: RecordingKey, window_id: str, names: Sequence[str]) -> Snapshot:
        """Atomically read the high-water mark, the window's cached result and ``names``."""
        ...

    async def commit(self, key: RecordingKey, window_id: str, seq: int,
                     versions: Mapping[str, int], records: Mapping[str, bytes],
                     result: bytes) -> CommitOutcome:
        """Atomically apply one window, or report why not (see the module doc).

        Args:
            versions: every record the computation read (or creates) -> the version
                it saw (0 = absent); any mismatch is a :class:`VersionConflict`.
            records: records to write; each must appear in ``versions``; its version
                becomes the expected one + 1.
            result: stored under the window (for duplicates) with the result TTL.
        """
        ...

    async def tracks(self, key: RecordingKey) -> dict[str, bytes]:
        """Every record of the recording (``"_meta"`` included); empty when unknown."""
        ...

    async def erase(self, key: RecordingKey) -> int:
        """Delete everything stored for the recording; returns how many keys went."""
        ...

    async def finish(self, key: RecordingKey, ttl_s: float) -> None:
        """Let the finished recording (records and results) expire ``ttl_s`` from now."""
        ...

    async def ping(self) -> float:
        """Round trip to the store (s)."""
        ...

    async def close(self) -> None:
        """Release connections."""
        ...


def check_commit_args(seq: int, versions: Mapping[str, int],
                      records: Mapping[str, bytes]) -> None:
    """Shared argument checks of both implementations (programming errors, not input).

    Raises:
        ValueError: a negative ``seq`` or version, or a record without an expected version.
    """
    if seq < 0:
        raise ValueError(f"seq must be >= 0, got {seq}")
    missing = sorted(set(records) - set(versions))
    if missing:
        raise ValueError(f"records without an expected version: {missing}")
    negative = sorted(n for n, v in versions.items() if v < 0)
    if negative:
        raise ValueError(f"versions must be >= 0: {negative}")
