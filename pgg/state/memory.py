"""In-process state store for embedded mode (one asyncio.Lock; same semantics as Redis).

TTLs are kept too (persons' data must not outlive its retention in embedded mode
either): expired recordings and results are dropped lazily when touched and by a
sweep at most once a second.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from pgg.state.store import (
    CommitOutcome,
    Committed,
    Duplicate,
    Late,
    RecordingKey,
    Snapshot,
    VersionConflict,
    check_commit_args,
)

_SWEEP_EVERY_S = 1.0


@dataclass
class _Recording:
    records: dict[str, bytes] = field(default_factory=dict)
    versions: dict[str, int] = field(default_factory=dict)
    hwm_seq: int = -1
    expires_at: float = float("inf")
    results: dict[str, tuple[bytes, float]] = field(default_factory=dict)  # -> (bytes, expiry)


class MemoryStore:
    """A :class:`pgg.state.store.StateStore` in a dict.

    Args:
        result_ttl_s: how long a window's result is kept for duplicate detection (s).
        recording_ttl_s: a recording expires this long after its last commit (s).
        clock: monotonic time source (s); tests inject a fake one.
    """

    def __init__(self, *, result_ttl_s: float = 600.0, recording_ttl_s: float = 7 * 86400.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._result_ttl_s = result_ttl_s
        self._recording_ttl_s = recording_ttl_s
        self._clock = clock
        self._lock = asyncio.Lock()
        self._data: dict[RecordingKey, _Recording] = {}
        self._last_sweep = -float("inf")

    def _get(self, key: RecordingKey, now: float) -> _Recording | None:
        rec = self._data.get(key)
        if rec is not None and rec.expires_at <= now:
            del self._data[key]
            return None
        return rec

    def _sweep(self, now: float) -> None:
        if now - self._last_sweep < _SWEEP_EVERY_S:
            return
        self._last_sweep = now
        for key in [k for k, r in self._data.items() if r.expires_at <= now]:
            del self._data[key]
        for rec in self._data.values():
            for wid in [w for w, (_, exp) in rec.results.items() if exp <= now]:
                del rec.results[wid]

    @staticmethod
    def _result(rec: _Recording | None, window_id: str, now: float) -> bytes | None:
        if rec is None or window_id not in rec.results:
            return None
        data, expires_at = rec.results[window_id]
        return data if expires_at > now else None

    async def read(self, key: RecordingKey, window_id: str, names: Sequence[str]) -> Snapshot:
        """See :meth:`pgg.state.store.StateStore.read`."""
        async with self._lock:
            now = self._clock()
            rec = self._get(key, now)
            if rec is None:
                return Snapshot(-1, None, {}, {n: 0 for n in names})
            return Snapshot(rec.hwm_seq, self._result(rec, window_id, now),
                            {n: rec.records[n] for n in names if n in rec.records},
                            {n: rec.versions.get(n, 0) for n in names})

    async def commit(self, key: RecordingKey, window_id: str, seq: int,
                     versions: Mapping[str, int], records: Mapping[str, bytes],
                     result: bytes) -> CommitOutcome:
        """See :meth:`pgg.state.store.StateStore.commit`."""
        check_commit_args(seq, versions, records)
        async with self._lock:
            now = self._clock()
            self._sweep(now)
            rec = self._get(key, now)
            cached = self._result(rec, window_id, now)
            if cached is not None:
                return Duplicate(cached)
            if rec is None:
                rec = _Recording()
            if seq <= rec.hwm_seq:
                return Late(rec.hwm_seq)
            bad = tuple(sorted(n for n, v in versions.items() if rec.versions.get(n, 0) != v))
            if bad:
                return VersionConflict(bad)
            for name, data in records.items():
                rec.records[name] = bytes(data)
                rec.versions[name] = versions[name] + 1
            rec.hwm_seq = seq
            rec.results[window_id] = (bytes(result), now + self._result_ttl_s)
            rec.expires_at = now + self._recording_ttl_s
            self._data[key] = rec
            return Committed()

    async def tracks(self, key: RecordingKey) -> dict[str, bytes]:
        """See :meth:`pgg.state.store.StateStore.tracks`."""
        async with self._lock:
            rec = self._get(key, self._clock())
            return {} if rec is None else dict(rec.records)

    async def erase(self, key: RecordingKey) -> int:
        """Drop the recording; counts records + results (as Redis would count keys)."""
        async with self._lock:
            rec = self._data.pop(key, None)
            return 0 if rec is None else len(rec.records) + len(rec.results)

    async def finish(self, key: RecordingKey, ttl_s: float) -> None:
        """See :meth:`pgg.state.store.StateStore.finish`; never extends a shorter TTL."""
        async with self._lock:
            now = self._clock()
            rec = self._get(key, now)
            if rec is None:
                return
            rec.expires_at = min(rec.expires_at, now + ttl_s)
            rec.results = {w: (d, min(exp, rec.expires_at)) for w, (d, exp) in rec.results.items()}

    async def ping(self) -> float:
        """Always reachable; 0 s."""
        return 0.0

    async def close(self) -> None:
        """Nothing to release."""
