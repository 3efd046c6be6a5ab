"""Apply one window to a stored recording exactly once: read -> compute -> atomic commit.

Policy (the service documents it): a window whose ``window_id`` was applied
already returns the stored result (retries, duplicates and races are applied
once); a window whose ``seq`` is not after the last applied one is late and
rejected with :class:`Conflict` (409); gaps in ``seq`` are allowed (dropped
windows). Concurrent windows of one recording are serialized by optimistic
concurrency: every window writes ``"_meta"``, so of two racing commits one sees a
:class:`VersionConflict` and re-reads, then usually finds the window applied.
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import TypeVar

from pgg.errors import Conflict, InvalidInput
from pgg.grounding.window import RecordingState
from pgg.schemas import Window
from pgg.state.records import META, decode_state, encode_state
from pgg.state.store import Committed, Duplicate, Late, RecordingKey, StateStore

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
            (:func:`pgg.grounding.window.tracker_tracks`: the live tracks of the
            stored trackers); the read is repeated with them before computing.

    Returns:
        ``(result bytes, duplicate)``: ``duplicate`` is True when the window had been
        applied already and the stored result is returned.

    Raises:
        InvalidInput: the window's ids do not form or match ``key``.
        Conflict: the window is late, or the state kept changing for every retry.
        UpstreamUnavailable: the store is unreachable (nothing was written, or all of
            it was: a commit is atomic).
        PggError: a stored record does not decode.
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
    for attempt in range(max_retries + 1):
        # A second read adds the records the first one names (``more``). Should
        # those change again in between, the commit's version check catches it
        # and the next attempt reads them.
        for _ in range(2):
            snap = await store.read(key, window.window_id, wanted)
            if snap.cached_result is not None:
                return snap.cached_result, True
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
                                     result)
        if isinstance(outcome, Committed):
            return result, False
        if isinstance(outcome, Duplicate):
            return outcome.result, True
        if isinstance(outcome, Late):
            raise _late(window.seq, outcome.hwm_seq)
        # A record we did not ask for may exist already: read it next time.
        wanted = sorted({*wanted, *outcome.names})
        await asyncio.sleep(random.uniform(0.0, min(_BACKOFF_CAP_S, 0.001 * 2 ** attempt)))
    raise Conflict(f"window {window.window_id!r}: the recording's state changed during each "
                   f"of {max_retries + 1} attempts; retry the request")
