"""Apply one window to a stored recording exactly once: read -> compute -> atomic commit.

Policy (the service documents it): a window whose ``window_id`` was applied
already returns the stored result (retries, duplicates and races are applied
once); a window whose ``seq`` is not after the last applied one is late and
rejected with :class:`Conflict` (409); gaps in ``seq`` are allowed (dropped
windows). Concurrent windows of one recording are serialized by optimistic
concurrency: every window writes ``"_meta"``, so of two racing commits one sees a
:class:`VersionConflict` and re-reads, then usually finds the window applied.

"The same window" is the same ``window_id`` with the same ``seq`` and frame times
(:func:`window_stamp`, stored with the result): a retry whose detections differ (a
detector re-run on the robot) still gets the stored result, but a body under an
applied ``window_id`` that is another window (a robot that restarted its window
counter within the result TTL) is a :class:`Conflict`, not someone else's result.
"""

from __future__ import annotations

import asyncio
import hashlib
import random
import struct
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import TypeVar

from pgg.errors import Conflict, InvalidInput
from pgg.grounding.window import RecordingState
from pgg.schemas import Window
from pgg.state.records import META, CorruptRecord, decode_state, encode_state
from pgg.state.store import Committed, Duplicate, Late, RecordingKey, Snapshot, StateStore

GroundFn = Callable[[RecordingState], Awaitable[tuple[bytes, RecordingState]]]
"""The compute step: partial state in, ``(result bytes, new partial state)`` out.

It may run more than once per window (once per commit attempt), so it must not
have side effects beyond its return value.
"""
Records = Mapping[str, bytes]
RecordsFn = Callable[[Records], Awaitable[tuple[bytes, Records]]]
"""The compute step on stored bytes: the partial state's records in, ``(result
bytes, the new partial state's records)`` out, each record as :func:`encode_state`
encodes it (``"_meta"`` included). Same rules as :data:`GroundFn`."""
_View = TypeVar("_View")
_BACKOFF_CAP_S = 0.05


def key_for(window: Window) -> RecordingKey:
    """The recording a window belongs to.

    Raises:
        InvalidInput: naming ``robot_id`` or ``recording_id`` when they cannot be a key.
    """
    return RecordingKey(window.robot_id, window.recording_id)


_STAMP = struct.Struct("<4s8sq")  # magic, digest of the frame times, seq
_STAMP_MAGIC = b"pgW1"


def window_stamp(window: Window) -> bytes:
    """What identifies a window besides its id: its ``seq``, time span and frame times.

    Stored before the window's result, so that a later body under the same
    ``window_id`` is recognised as a retry of it or as another window.
    """
    times = struct.pack(f"<{2 + len(window.frames)}d", window.t_start_s, window.t_end_s,
                        *(f.t_s for f in window.frames))
    return _STAMP.pack(_STAMP_MAGIC, hashlib.blake2b(times, digest_size=8).digest(),
                       window.seq)


def _stored_result(window: Window, stamp: bytes, stored: bytes) -> bytes:
    """The result part of a stored result, after checking that it is ``window``'s.

    Raises:
        Conflict: the stored result is another window's with the same ``window_id``.
    """
    head = stored[:_STAMP.size]
    if head == stamp:
        return stored[_STAMP.size:]
    if len(head) == _STAMP.size and head.startswith(_STAMP_MAGIC):
        seq = _STAMP.unpack(head)[2]
        other = (f"seq {seq}, not {window.seq}" if seq != window.seq
                 else "other frame times or time span")
        raise Conflict(f"window_id {window.window_id!r} was applied already to another "
                       f"window ({other}); window ids must be unique within a recording")
    return stored  # stored without a stamp (by a version before stamps)


def _check_whole(snap: Snapshot) -> None:
    """Raise unless the snapshot holds all of a recording's bookkeeping or none of it.

    Every commit writes ``"_meta"`` with its version and the high-water mark together
    (the first one creates all three), and they expire together, so one without the
    others means the store dropped part of the recording: a Redis that evicts keys
    (``maxmemory-policy`` other than ``noeviction``). Going on would silently restart
    its tracks and pseudonyms under the old high-water mark (records lost), or accept
    late windows and re-apply replays (high-water mark lost).

    Raises:
        CorruptRecord: naming ``"_meta"``.
    """
    has = {"the _meta record": META in snap.tracks,
           "its version": snap.versions.get(META, 0) > 0,
           "the high-water mark": snap.hwm_seq >= 0}
    if len(set(has.values())) > 1:
        lost = ", ".join(k for k, v in has.items() if not v)
        raise CorruptRecord(META, f"the state store lost {lost} of this recording but "
                                  "kept the rest (keys evicted? Redis must run with "
                                  "maxmemory-policy noeviction); erase the recording "
                                  "to start it anew")


def _late(seq: int, hwm: int) -> Conflict:
    return Conflict(f"window seq {seq} is not after the last applied seq {hwm}; "
                    "late windows are rejected")


async def apply_window(store: StateStore, key: RecordingKey, window: Window, ground: GroundFn,
                       names: Sequence[str], max_retries: int = 8,
                       more: Callable[[RecordingState], Sequence[str]] | None = None,
                       ) -> tuple[bytes, bool]:
    """Fold ``window`` into the stored recording ``key`` once and return its result.

    Args:
        store: where the recording lives.
        key: the window's recording (must match its ids).
        window: the window; ``window_id`` makes it idempotent, ``seq`` orders it.
        ground: the compute step (see :data:`GroundFn`).
        names: records the window reads and writes (:func:`touched_tracks`);
            ``"_meta"`` is added. Records that ``ground`` creates beyond these are
            written too (as new, version 0 expected).
        max_retries: re-reads after a version conflict before giving up.
        more: records to read as well, known only from the records read
            (:func:`pgg.grounding.window_tracking.tracker_tracks`: the live tracks of the
            stored trackers); the read is repeated with them before computing.

    Returns:
        ``(result bytes, duplicate)``: ``duplicate`` is True when the window had been
        applied already and the stored result is returned.

    Raises:
        InvalidInput: the window's ids do not form or match ``key``.
        Conflict: the window is late, its ``window_id`` was applied to another window
            (:func:`window_stamp`), or the state kept changing for every retry.
        UpstreamUnavailable: the store is unreachable (nothing was written, or all of
            it was: a commit is atomic).
        PggError: a stored record does not decode, or the store kept only part of
            the recording (:class:`~pgg.state.records.CorruptRecord`).
    """
    async def step(state: RecordingState) -> tuple[bytes, Records]:
        result, new_state = await ground(state)
        return result, encode_state(new_state)

    return await _apply(store, key, window, decode_state, step, names, max_retries, more)


async def apply_records(store: StateStore, key: RecordingKey, window: Window,
                        ground: RecordsFn, names: Sequence[str], max_retries: int = 8,
                        more: Callable[[Records], Sequence[str]] | None = None,
                        ) -> tuple[bytes, bool]:
    """:func:`apply_window` on the stored bytes: ``ground`` and ``more`` get the records
    as read, undecoded, and ``ground``'s records are committed as they are.

    For a compute step that only forwards records (a remote grounding stage), this
    saves decoding and re-encoding the state around it; every guarantee of
    :func:`apply_window` holds (exactly once by ``window_id``, late windows
    rejected, version-checked atomic commit of the records that changed). The
    caller checks records that come from elsewhere
    (:func:`pgg.state.records.check_records`) before returning them.

    Args and Returns: as :func:`apply_window`, with ``ground`` a :data:`RecordsFn`.

    Raises:
        InvalidInput, Conflict, UpstreamUnavailable: as :func:`apply_window`.
    """
    def as_read(records: Records) -> Records:
        return records

    return await _apply(store, key, window, as_read, ground, names, max_retries, more)


async def _apply(store: StateStore, key: RecordingKey, window: Window,
                 view: Callable[[Records], _View],
                 ground: Callable[[_View], Awaitable[tuple[bytes, Records]]],
                 names: Sequence[str], max_retries: int,
                 more: Callable[[_View], Sequence[str]] | None) -> tuple[bytes, bool]:
    """The read -> compute -> commit loop; ``view`` makes what ``more`` and ``ground``
    see of the records read (decoded once per read)."""
    if key_for(window) != key:
        raise InvalidInput("recording_id", f"window belongs to {window.robot_id!r}/"
                                           f"{window.recording_id!r}, not {key.robot_id!r}/"
                                           f"{key.recording_id!r}")
    wanted = sorted({*names, META})
    stamp = window_stamp(window)
    for attempt in range(max_retries + 1):
        # A second read adds the records the first one names (``more``). Should
        # those change again in between, the commit's version check catches it
        # and the next attempt reads them.
        for _ in range(2):
            snap = await store.read(key, window.window_id, wanted)
            if snap.cached_result is not None:
                return _stored_result(window, stamp, snap.cached_result), True
            _check_whole(snap)
            if window.seq <= snap.hwm_seq:
                raise _late(window.seq, snap.hwm_seq)
            state = view(snap.tracks)
            extra = set(more(state)) - set(wanted) if more is not None else set()
            if not extra:
                break
            wanted = sorted({*wanted, *extra})
        result, records = await ground(state)
        versions = {n: snap.versions.get(n, 0) for n in {*wanted, *records}}
        changed = {n: b for n, b in records.items() if snap.tracks.get(n) != b}
        outcome = await store.commit(key, window.window_id, window.seq, versions, changed,
                                     stamp + result)
        if isinstance(outcome, Committed):
            return result, False
        if isinstance(outcome, Duplicate):
            return _stored_result(window, stamp, outcome.result), True
        if isinstance(outcome, Late):
            raise _late(window.seq, outcome.hwm_seq)
        # A record we did not ask for may exist already: read it next time.
        wanted = sorted({*wanted, *outcome.names})
        await asyncio.sleep(random.uniform(0.0, min(_BACKOFF_CAP_S, 0.001 * 2 ** attempt)))
    raise Conflict(f"window {window.window_id!r}: the recording's state changed during each "
                   f"of {max_retries + 1} attempts; retry the request")
