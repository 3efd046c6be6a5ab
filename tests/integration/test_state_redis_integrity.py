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


class _CommitDuringScan(RedisStore):
    """An erase whose SCAN is overtaken by a window's commit (keys written during a
    SCAN may be missed by it): the window read the recording before the erase."""

    def __init__(self, url: str, window_commit: Any) -> None:
        super().__init__(url)
        self.window_commit = window_commit
        self.outcome: Any = None

    async def _scan(self, key: RecordingKey, *args: Any) -> list[bytes]:
        found = await super()._scan(key, *args)
        if self.outcome is None:
            self.outcome = await self.window_commit()
        return found


def test_a_window_committed_during_an_erase_leaves_nothing_of_the_recording(
        redis_server: Any) -> None:
    async def run() -> None:
        window = RedisStore(redis_server.url)
        try:
            await window.commit(KEY, "w0", 0, {META: 0}, {META: b"m0"}, b"persons at 0")
            snap = await window.read(KEY, "w1", [META])

            async def commit_w1() -> Any:  # what the window computed from ``snap``
                return await window.commit(KEY, "w1", 1, snap.versions, {META: b"m1"},
                                           b"persons at 1")

            eraser = _CommitDuringScan(redis_server.url, commit_w1)
            try:
                assert await eraser.erase(KEY) > 0
            finally:
                await eraser.close()
            # It read the erased state, so it may not commit after the erase began.
            assert isinstance(eraser.outcome, VersionConflict)
            assert await window.tracks(KEY) == {}
            again = await window.read(KEY, "w1", [META])
            assert (again.hwm_seq, again.cached_result) == (-1, None)
        finally:
            await window.close()
    asyncio.run(run())
    raw = _raw(redis_server.url)
    try:
        assert raw.keys("*") == []  # no result of the erased recording is left
    finally:
        raw.close()


@pytest.mark.parametrize(("lost", "what"), [
    (["rec"], "the _meta record"),
    (["ver"], "its version"),
    (["meta"], "the high-water mark"),
    (["rec", "ver"], "the _meta record, its version"),
])
def test_a_recording_that_lost_some_of_its_keys_is_an_error_not_a_restart(
        redis_server: Any, lost: Sequence[str], what: str) -> None:
    """As an evicting Redis leaves it: the window must not silently start the
    recording anew (tracks and pseudonyms again from 1) or accept a late window."""
    async def run() -> None:
        store = RedisStore(redis_server.url)
        try:
            for seq in range(2):
                await apply_window(store, KEY, _window(seq), _count, [])
            raw = _raw(redis_server.url)
            raw.delete(*(KEY.prefix() + k for k in lost))
            left = sorted(raw.keys("*"))
            raw.close()
            with pytest.raises(CorruptRecord, match=f"lost {what} of this recording.*"
                                                    "maxmemory-policy noeviction"):
                await apply_window(store, KEY, _window(2), _count, [])
            raw = _raw(redis_server.url)
            assert sorted(raw.keys("*")) == left  # nothing written
            raw.close()
            await store.erase(KEY)  # the way out
            assert await apply_window(store, KEY, _window(3), _count, []) == (b"ok", False)
        finally:
            await store.close()
    asyncio.run(run())


@pytest.mark.parametrize(("maxmemory", "policy", "ready"), [
    ("0", "allkeys-lru", True),           # no limit: nothing is ever evicted
    ("100mb", "noeviction", True),
    ("100mb", "allkeys-lru", False),
    ("100mb", "volatile-ttl", False),     # every pgg key has a TTL
    ("100mb", "volatile-lru", False),     # ElastiCache's default
])
def test_readiness_refuses_a_redis_that_may_evict_state(
        redis_server: Any, maxmemory: str, policy: str, ready: bool) -> None:
    raw = _raw(redis_server.url)
    raw.config_set("maxmemory", maxmemory)
    raw.config_set("maxmemory-policy", policy)
    raw.close()

    async def run() -> None:
        store = RedisStore(redis_server.url)
        try:
            if ready:
                assert await store.ping() >= 0.0
            else:
                with pytest.raises(UpstreamUnavailable,
                                   match=f"maxmemory-policy is {policy}.*noeviction"):
                    await store.ping()
        finally:
            await store.close()
    asyncio.run(run())


def test_a_user_without_scripting_is_unavailable_and_not_ready(redis_server: Any) -> None:
    """A Redis ACL without EVAL/EVALSHA: 503 for the window, readiness fails, not a 500."""
    raw = _raw(redis_server.url)
    raw.execute_command("ACL", "SETUSER", "default", "-@scripting")
    raw.close()

    async def run() -> None:
        store = RedisStore(redis_server.url)
        try:
            with pytest.raises(UpstreamUnavailable, match=r"commit failed: .*evalsha"):
                await store.commit(KEY, "w0", 0, {META: 0}, {META: b"m"}, b"R")
            with pytest.raises(UpstreamUnavailable, match="ping failed"):
                await store.ping()
        finally:
            await store.close()
    asyncio.run(run())


def test_readiness_refuses_a_replica(redis_factory: Any) -> None:
    """A replica (read-only, or writable and then overwritten by its next sync) cannot
    keep recording state: not ready, naming its master, where before it was ready and
    every window was a 503."""
    master, replica = redis_factory(), redis_factory()
    host, port = master.url.removeprefix("redis://").split("/")[0].split(":")
    raw = _raw(replica.url)
    raw.execute_command("REPLICAOF", host, port)
    raw.close()

    async def run() -> None:
        store = RedisStore(replica.url)
        try:
            with pytest.raises(UpstreamUnavailable, match=f"replica of {host}:{port}.*master"):
                await store.ping()
        finally:
            await store.close()
        store = RedisStore(master.url)
        try:
            assert await store.ping() >= 0.0
        finally:
            await store.close()
    asyncio.run(run())
