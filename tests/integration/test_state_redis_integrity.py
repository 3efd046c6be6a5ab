"""What the state layer keeps whole when Redis misbehaves or is misconfigured: seqs
past 2^53, an erase raced by a commit, keys lost to eviction, an evicting or
script-denying Redis in readiness. Each test starts its own redis-server.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from typing import Any

import pytest
import redis

from pgg.errors import UpstreamUnavailable
from pgg.grounding.window import RecordingState
from pgg.schemas import Window
from pgg.state import MemoryStore, RecordingKey, apply_window
from pgg.state.records import META, CorruptRecord
from pgg.state.redis_store import RedisStore
from pgg.state.store import Committed, Late, StateStore, VersionConflict

KEY = RecordingKey("robot-1", "rec-1")


def _raw(url: str) -> redis.Redis:
    return redis.Redis.from_url(url, socket_timeout=2.0)


def _window(seq: int) -> Window:
    frame = {"t_s": float(seq), "pose": {"lat_deg": 47.0, "lon_deg": 9.5, "alt_m": 0.0,
                                         "yaw_rad": 0.0}, "detections": []}
    return Window.model_validate({
        "robot_id": KEY.robot_id, "recording_id": KEY.recording_id, "window_id": f"w{seq}",
        "seq": seq, "t_start_s": float(seq), "t_end_s": seq + 0.5, "frames": [frame],
        "camera": {"width_px": 10, "height_px": 10, "fx_px": 5.0, "fy_px": 5.0,
                   "cx_px": 5.0, "cy_px": 5.0}})


async def _count(state: RecordingState) -> tuple[bytes, RecordingState]:
    state.windows_applied += 1
    return b"ok", state


@pytest.mark.parametrize("kind", ["memory", "redis"])
def test_seqs_past_2_53_are_ordered_exactly(kind: str, request: pytest.FixtureRequest) -> None:
    """Lua numbers are doubles: 2^53 + 1 == 2^53 there, yet both are valid seqs."""
    seqs = [2**53, 2**53 + 1, 2**53 + 2, 2**63 - 2, 2**63 - 1]

    async def run() -> None:
        store: StateStore = (MemoryStore() if kind == "memory"
                             else RedisStore(request.getfixturevalue("redis_server").url))
        try:
            for i, seq in enumerate(seqs):
                assert await store.commit(KEY, f"w{i}", seq, {"a": i}, {"a": b"%d" % i},
                                          b"R") == Committed(), seq
            # the exact high-water mark comes back, not a double near it
            assert await store.commit(KEY, "late", 2**63 - 2, {"a": 5}, {"a": b"x"},
                                      b"") == Late(2**63 - 1)
            assert (await store.read(KEY, "w", [])).hwm_seq == 2**63 - 1
        finally:
            await store.close()
    asyncio.run(run())
