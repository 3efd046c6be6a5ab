"""Gateway-only metrics: windows by outcome, skipped detections, state-store latency (a
timing store wrapper)."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

from prometheus_client import Counter, Histogram

from pgg.errors import PggError
from pgg.pipeline import Submitted
from pgg.state import RecordingKey, Snapshot, StateStore
from pgg.state.store import CommitOutcome
from services.common.metrics import (
    ServiceMetrics,
    augmentation_counter,
    batch_histogram,
    count_augmentation,
)

STORE_BUCKETS_S = (0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.5)


class GatewayMetrics(ServiceMetrics):
    """:class:`ServiceMetrics` plus ``pgg_windows_total``, ``pgg_detections_skipped_total``,
    ``pgg_state_store_seconds``, ``pgg_augmentations_total`` (by path and fallback: LLM
    failures show here) and (in-process grounding) ``pgg_grounding_batch_windows``.
    REST and gRPC windows count alike (:meth:`count_window`, :meth:`count_rejected`)."""

    def __init__(self) -> None:
        super().__init__("gateway")
        self.windows = Counter("pgg_windows_total", "Windows processed by outcome",
                               ["outcome"], registry=self.registry)
        self.skipped = Counter("pgg_detections_skipped_total",
                               "Detections not grounded, by reason (no_depth, off_map, ...)",
                               ["reason"], registry=self.registry)
        self.store_seconds = Histogram("pgg_state_store_seconds",
                                       "State store call latency by operation (s)",
                                       ["op"], buckets=STORE_BUCKETS_S, registry=self.registry)
        self.batch_windows = batch_histogram(self.registry)
        self.augmentations = augmentation_counter(self.registry)

    def count_window(self, done: Submitted) -> None:
        """A window answered: applied or a duplicate, and what its grounding skipped."""
        self.windows.labels("duplicate" if done.duplicate else "applied").inc()
        if done.augmentation is not None:
            count_augmentation(self.augmentations, done.augmentation)
        for reason, n in done.skipped.items():
            if n:
                self.skipped.labels(reason).inc(n)

    def count_rejected(self, exc: PggError) -> None:
        """A window refused (``rejected_<error class>``)."""
        self.windows.labels(f"rejected_{type(exc).__name__}").inc()


class TimedStore:
    """A :class:`StateStore` that observes each call's latency (errors included)."""

    def __init__(self, inner: StateStore, histogram: Histogram) -> None:
        self.inner = inner
        self._h = {op: histogram.labels(op) for op in
                   ("read", "commit", "tracks", "erase", "finish", "ping")}

    async def read(self, key: RecordingKey, window_id: str, names: Sequence[str]) -> Snapshot:
        t0 = time.perf_counter()
        try:
            return await self.inner.read(key, window_id, names)
        finally:
            self._h["read"].observe(time.perf_counter() - t0)

    async def commit(self, key: RecordingKey, window_id: str, seq: int,
                     versions: Mapping[str, int], records: Mapping[str, bytes],
                     result: bytes) -> CommitOutcome:
        t0 = time.perf_counter()
        try:
            return await self.inner.commit(key, window_id, seq, versions, records, result)
        finally:
            self._h["commit"].observe(time.perf_counter() - t0)

    async def tracks(self, key: RecordingKey) -> dict[str, bytes]:
        t0 = time.perf_counter()
        try:
            return await self.inner.tracks(key)
        finally:
            self._h["tracks"].observe(time.perf_counter() - t0)

    async def erase(self, key: RecordingKey) -> int:
        t0 = time.perf_counter()
        try:
            return await self.inner.erase(key)
        finally:
            self._h["erase"].observe(time.perf_counter() - t0)

    async def finish(self, key: RecordingKey, ttl_s: float) -> None:
        t0 = time.perf_counter()
        try:
            await self.inner.finish(key, ttl_s)
        finally:
            self._h["finish"].observe(time.perf_counter() - t0)

    async def ping(self) -> float:
        t0 = time.perf_counter()
        try:
            return await self.inner.ping()
        finally:
            self._h["ping"].observe(time.perf_counter() - t0)

    async def close(self) -> None:
        await self.inner.close()
