"""One behavioural suite for both state stores (MemoryStore and RedisStore on a real
redis-server), plus the Redis-only properties: TTLs, erase, faults, memory per track.
"""

from __future__ import annotations

import asyncio
import json
import math
import random
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

import numpy as np
import pytest
import redis

from pgg.errors import Conflict, UpstreamUnavailable
from pgg.grounding.belief import TrackBelief
from pgg.grounding.kalman import KalmanState
from pgg.grounding.persons import PersonTrack
from pgg.grounding.window import RecordingState, ground_window, touched_tracks
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import Window
from pgg.state import MemoryStore, RecordingKey, apply_window, encode_state, key_for
from pgg.state.records import META, decode_state
from pgg.state.redis_store import RedisStore
from pgg.state.store import Committed, Duplicate, Late, StateStore, VersionConflict

KEY = RecordingKey("robot-1", "rec-1")
OTHER = RecordingKey("robot-1", "rec-2")
N_WINDOWS = 6


@pytest.fixture(scope="module")
def walk() -> tuple[OsmMap, list[Window]]:
    from pgg.sim.walk import WalkConfig, walk_windows

    osm_map = load_map(BUNDLED_MAP)
    windows, _ = walk_windows(osm_map, WalkConfig(seed=5, n_windows=N_WINDOWS))
    return osm_map, windows


GROUND_CALLS = [0]


def _ground(osm_map: OsmMap, window: Window) -> Callable[..., Any]:
    async def ground(state: RecordingState) -> tuple[bytes, RecordingState]:
        GROUND_CALLS[0] += 1
        await asyncio.sleep(0)  # let racing clients interleave here
        result, new_state = ground_window(osm_map, window, state)
        facts = [f.model_dump(mode="json") for f in result.facts]
        return json.dumps({"facts": facts, "counts": result.counts}, sort_keys=True).encode(), \
            new_state
    return ground


async def _apply(store: StateStore, osm_map: OsmMap, window: Window) -> tuple[bytes, bool]:
    return await apply_window(store, key_for(window), window, _ground(osm_map, window),
                              touched_tracks(window))


@pytest.fixture(scope="module")
def reference(walk: tuple[OsmMap, list[Window]]) -> tuple[list[bytes], list[dict[str, bytes]]]:
    """Results and stored records after each window of one clean sequential pass."""
    osm_map, windows = walk
    store = MemoryStore()

    async def run() -> tuple[list[bytes], list[dict[str, bytes]]]:
        results: list[bytes] = []
        states: list[dict[str, bytes]] = [{}]
        for window in windows:
            result, dup = await _apply(store, osm_map, window)
            assert not dup
            results.append(result)
            states.append(await store.tracks(key_for(window)))
        return results, states

    return asyncio.run(run())


Factory = Callable[[], StateStore]


@pytest.fixture(params=["memory", "redis"])
def backend(request: pytest.FixtureRequest) -> tuple[str, Factory]:
    """``(kind, new_client)``: every client of one backend sees the same data."""
    if request.param == "memory":
        shared = MemoryStore()
        return "memory", lambda: shared
    server = request.getfixturevalue("redis_server")
    return "redis", lambda: RedisStore(server.url, result_ttl_s=600, recording_ttl_s=3600)


@asynccontextmanager
async def _client(factory: Factory) -> AsyncIterator[StateStore]:
    store = factory()
    try:
        yield store
    finally:
        await store.close()


def test_read_of_an_unknown_recording_is_empty(backend: tuple[str, Factory]) -> None:
    async def run() -> None:
        async with _client(backend[1]) as store:
            snap = await store.read(KEY, "w0", ["a", META])
            assert (snap.hwm_seq, snap.cached_result, snap.tracks) == (-1, None, {})
            assert snap.versions == {"a": 0, META: 0}
            assert await store.tracks(KEY) == {}
            assert await store.ping() >= 0.0
    asyncio.run(run())


def test_commit_then_read(backend: tuple[str, Factory]) -> None:
    async def run() -> None:
        async with _client(backend[1]) as store:
            out = await store.commit(KEY, "w0", 0, {"a": 0, "b": 0}, {"a": b"\x00A"}, b"R0")
            assert out == Committed()
            snap = await store.read(KEY, "w1", ["a", "b"])
            assert snap.hwm_seq == 0 and snap.cached_result is None
            assert snap.tracks == {"a": b"\x00A"} and snap.versions == {"a": 1, "b": 0}
            assert await store.commit(KEY, "w1", 3, {"a": 1}, {"a": b"A2"}, b"R1") == Committed()
            snap = await store.read(KEY, "w1", ["a"])
            assert (snap.hwm_seq, snap.cached_result, snap.versions) == (3, b"R1", {"a": 2})
            assert await store.tracks(KEY) == {"a": b"A2"}
            assert await store.tracks(OTHER) == {}
    asyncio.run(run())


def test_duplicate_window_returns_the_stored_result(backend: tuple[str, Factory]) -> None:
    async def run() -> None:
        async with _client(backend[1]) as store:
            await store.commit(KEY, "w0", 0, {"a": 0}, {"a": b"1"}, b"first")
            # Whatever else the replay carries, the stored result wins and nothing is written.
            assert await store.commit(KEY, "w0", 7, {"a": 0}, {"a": b"2"}, b"second") \
                == Duplicate(b"first")
            snap = await store.read(KEY, "w0", ["a"])
            assert (snap.cached_result, snap.hwm_seq, snap.tracks) == (b"first", 0, {"a": b"1"})
    asyncio.run(run())


def test_late_seq_is_rejected_and_gaps_are_allowed(backend: tuple[str, Factory]) -> None:
    async def run() -> None:
        async with _client(backend[1]) as store:
            await store.commit(KEY, "w5", 5, {"a": 0}, {"a": b"1"}, b"R5")
            assert await store.commit(KEY, "w5b", 5, {"a": 1}, {"a": b"x"}, b"") == Late(5)
            assert await store.commit(KEY, "w3", 3, {"a": 1}, {"a": b"x"}, b"") == Late(5)
            assert await store.commit(KEY, "w9", 9, {"a": 1}, {"a": b"2"}, b"R9") == Committed()
            assert await store.tracks(KEY) == {"a": b"2"}
    asyncio.run(run())


def test_version_conflict_writes_nothing(backend: tuple[str, Factory]) -> None:
    async def run() -> None:
        async with _client(backend[1]) as store:
            await store.commit(KEY, "w0", 0, {"a": 0, "b": 0}, {"a": b"1", "b": b"1"}, b"R0")
            out = await store.commit(KEY, "w1", 1, {"b": 0, "a": 0, "c": 0},
                                     {"a": b"X", "c": b"X"}, b"R1")
            assert out == VersionConflict(("a", "b"))
            snap = await store.read(KEY, "w1", ["a", "b", "c"])
            assert snap.hwm_seq == 0 and snap.cached_result is None
            assert snap.tracks == {"a": b"1", "b": b"1"}
            assert snap.versions == {"a": 1, "b": 1, "c": 0}
    asyncio.run(run())


def test_replaying_every_window_twice_equals_one_pass(
        backend: tuple[str, Factory], walk: tuple[OsmMap, list[Window]],
        reference: tuple[list[bytes], list[dict[str, bytes]]]) -> None:
    osm_map, windows = walk
    results, states = reference

    async def run() -> None:
        async with _client(backend[1]) as store:
            for i, window in enumerate(windows):
                assert await _apply(store, osm_map, window) == (results[i], False)
                assert await _apply(store, osm_map, window) == (results[i], True)
            assert await store.tracks(KEY_WALK) == states[-1]
            assert decode_state(states[-1]).windows_applied == len(windows)
            with pytest.raises(Conflict, match="not after the last applied seq"):
                late = windows[2].model_copy(update={"window_id": "new-id"})
                await _apply(store, osm_map, late)
    asyncio.run(run())


KEY_WALK = RecordingKey("demo-wheelchair", "demo-walk-5")


def test_two_clients_racing_apply_each_window_once(
        backend: tuple[str, Factory], walk: tuple[OsmMap, list[Window]],
        reference: tuple[list[bytes], list[dict[str, bytes]]]) -> None:
    """Two gateways replay the whole recording concurrently (each its own connection)."""
    osm_map, windows = walk
    results, states = reference

    async def gateway(store: StateStore) -> list[bytes]:
        out = []
        for window in windows:
            out.append((await _apply(store, osm_map, window))[0])
        return out

    async def run() -> None:
        async with _client(backend[1]) as a, _client(backend[1]) as b:
            GROUND_CALLS[0] = 0
            got_a, got_b = await asyncio.gather(gateway(a), gateway(b))
            assert got_a == got_b == results
            assert await a.tracks(KEY_WALK) == states[-1]
            # Both computed some windows before either committed: the race was real, and
            # the commit, not luck, kept it exactly once.
            assert GROUND_CALLS[0] > len(windows)
    asyncio.run(run())


def test_erase_removes_everything_of_one_recording(
        backend: tuple[str, Factory], request: pytest.FixtureRequest) -> None:
    async def run() -> None:
        async with _client(backend[1]) as store:
            for key in (KEY, OTHER):
                for seq in range(3):
                    await store.commit(key, f"w{seq}", seq, {"a": seq}, {"a": b"x"}, b"R")
            assert await store.erase(KEY) > 0
            assert await store.tracks(KEY) == {}
            snap = await store.read(KEY, "w0", ["a"])
            assert (snap.hwm_seq, snap.cached_result) == (-1, None)
            assert await store.tracks(OTHER) == {"a": b"x"}
            assert await store.erase(KEY) == 0
    asyncio.run(run())
    if backend[0] == "redis":
        raw = redis.Redis.from_url(request.getfixturevalue("redis_server").url)
        try:
            assert raw.keys(KEY.prefix().replace("{", "\\{") + "*") == []
            assert sorted(raw.keys("*")) != []  # the other recording is still there
            left = raw.keys(OTHER.prefix() + "*")
            assert len(left) == 3 + 3  # rec, ver, meta + 3 results
            everything: list[bytes] = raw.keys("*")  # type: ignore[assignment]
            assert all(k.startswith(OTHER.prefix().encode()) for k in everything)
        finally:
            raw.close()


# --- Redis only ----------------------------------------------------------------------------


def _raw(url: str) -> redis.Redis:
    return redis.Redis.from_url(url, socket_timeout=2.0)


def test_ttls_are_set_refreshed_and_shortened_by_finish(redis_server: Any) -> None:
    prefix = KEY.prefix()

    async def run() -> None:
        store = RedisStore(redis_server.url, result_ttl_s=60, recording_ttl_s=3600)
        try:
            await store.commit(KEY, "w0", 0, {"a": 0}, {"a": b"1"}, b"R0")
            raw = _raw(redis_server.url)
            names = [prefix + s for s in ("rec", "ver", "meta")]
            assert all(3_500_000 < raw.pttl(k) <= 3_600_000 for k in names)
            assert 55_000 < raw.pttl(prefix + "w:w0") <= 60_000
            raw.pexpire(prefix + "rec", 10_000)
            await store.commit(KEY, "w1", 1, {"a": 1}, {"a": b"2"}, b"R1")
            assert raw.pttl(prefix + "rec") > 3_500_000  # every commit refreshes
            await store.finish(KEY, 30.0)
            keys = raw.keys(prefix.replace("{", "\\{") + "*")
            assert len(keys) == 5
            assert all(0 < raw.pttl(k) <= 30_000 for k in keys)
            await store.finish(KEY, 3000.0)  # never extends
            assert all(0 < raw.pttl(k) <= 30_000 for k in keys)
            raw.close()
        finally:
            await store.close()
    asyncio.run(run())


def test_commit_survives_a_flushed_script_cache(redis_server: Any) -> None:
    async def run() -> None:
        store = RedisStore(redis_server.url)
        try:
            await store.commit(KEY, "w0", 0, {"a": 0}, {"a": b"1"}, b"R0")
            raw = _raw(redis_server.url)
            raw.script_flush()
            raw.close()
            assert await store.commit(KEY, "w1", 1, {"a": 1}, {"a": b"2"}, b"R1") == Committed()
        finally:
            await store.close()
    asyncio.run(run())


def test_redis_killed_between_windows_fails_fast_and_resumes(
        redis_factory: Any, walk: tuple[OsmMap, list[Window]],
        reference: tuple[list[bytes], list[dict[str, bytes]]]) -> None:
    """AOF with fsync always, so a restart keeps what was acknowledged (as deployed)."""
    server = redis_factory(persistent=True)
    osm_map, windows = walk
    results, states = reference
    half = N_WINDOWS // 2

    async def run() -> None:
        store = RedisStore(server.url, socket_timeout_s=1.0)
        try:
            for window in windows[:half]:
                await _apply(store, osm_map, window)
            assert await store.tracks(KEY_WALK) == states[half]
            server.stop()
            for call in (lambda: _apply(store, osm_map, windows[half]),
                         lambda: store.read(KEY_WALK, "w", ["a"]), store.ping,
                         lambda: store.tracks(KEY_WALK)):
                t0 = time.perf_counter()
                with pytest.raises(UpstreamUnavailable, match="state store"):
                    await call()
                assert time.perf_counter() - t0 < 2.5
            server.start()
            # Same client, no reconnect by hand; the state before the kill is intact.
            assert await store.tracks(KEY_WALK) == states[half]
            for i, window in enumerate(windows[half:], start=half):
                assert await _apply(store, osm_map, window) == (results[i], False)
            assert await store.tracks(KEY_WALK) == states[-1]
        finally:
            await store.close()
    asyncio.run(run())


def test_hung_redis_times_out_within_the_socket_timeout(redis_server: Any) -> None:
    async def run() -> None:
        store = RedisStore(redis_server.url, socket_timeout_s=0.5)
        try:
            await store.ping()
            redis_server.pause()
            t0 = time.perf_counter()
            with pytest.raises(UpstreamUnavailable):
                await store.commit(KEY, "w0", 0, {"a": 0}, {"a": b"1"}, b"R0")
            assert time.perf_counter() - t0 < 2.0
            redis_server.resume()
            # The timed-out commit may or may not have run; a retry is exactly-once anyway.
            out = await store.commit(KEY, "w0", 0, {"a": 0}, {"a": b"1"}, b"R0")
            assert out in (Committed(), Duplicate(b"R0"))
            assert await store.tracks(KEY) == {"a": b"1"}
        finally:
            await store.close()
    asyncio.run(run())


def test_commits_raced_by_kills_are_all_or_nothing(
        redis_factory: Any, walk: tuple[OsmMap, list[Window]],
        reference: tuple[list[bytes], list[dict[str, bytes]]]) -> None:
    """Kill -9 at random moments while windows are applied; after each restart the stored
    state is exactly the sequential pass after some number of windows, never in between."""
    server = redis_factory(persistent=True)
    osm_map, windows = walk
    _, states = reference
    rng = random.Random(4)

    async def run() -> None:
        store = RedisStore(server.url, socket_timeout_s=1.0)
        try:
            t0 = time.perf_counter()
            for window in windows:
                await _apply(store, osm_map, window)
            pass_s = time.perf_counter() - t0
            applied = set()
            for _round in range(6):
                await store.erase(KEY_WALK)
                killer = threading.Timer(rng.uniform(0.0, pass_s), server.stop)
                killer.start()
                with pytest.raises(UpstreamUnavailable):
                    for window in windows:
                        await _apply(store, osm_map, window)
                    raise UpstreamUnavailable("not killed in time")  # every window applied
                killer.join()
                server.start()
                stored = await store.tracks(KEY_WALK)
                n = decode_state(stored).windows_applied if stored else 0
                applied.add(n)
                assert stored == states[n]
                snap = await store.read(KEY_WALK, "x", [])
                assert snap.hwm_seq == n - 1
            assert len(applied) > 1, applied  # kills landed at different points of the run
        finally:
            await store.close()
    asyncio.run(run())


def _person(n_obs: int, seed: int) -> PersonTrack:
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(4, 4))
    P = P @ P.T
    P[1, 0] = np.nextafter(P[0, 1], np.inf)  # as a Kalman update leaves it: symmetric to rounding
    r = [np.diag(rng.uniform(0.5, 2.0, 2)) for _ in range(n_obs)]
    return PersonTrack(KalmanState(rng.normal(size=4), P, 30.0, n_obs),
                       t_s=(np.arange(n_obs) * 0.2).tolist(),
                       z_enu=[(float(a), float(b)) for a, b in rng.normal(size=(n_obs, 2))],
                       r_enu=r, pseudonym=f"Person_{seed:02d}")


def test_redis_bytes_per_active_track(redis_server: Any, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    """MEMORY USAGE of the recording's hashes / tracks for 25 buildings (top-8 beliefs) and
    25 persons with 60 observations each; the issue's target is <= 4 KB per track."""
    beliefs = {f"building:b{i}": TrackBelief(
        np.arange(i, i + 8, dtype=np.int64), np.full(8, math.log(1 / 9)), math.log(1 / 9),
        -3.0, 40, 12.0, 40) for i in range(25)}
    persons = {f"person:p{i}": _person(60, i) for i in range(25)}
    state = RecordingState(beliefs=beliefs, persons=persons, n_persons=25, windows_applied=20)
    records = encode_state(state)

    async def run() -> None:
        store = RedisStore(redis_server.url)
        try:
            assert await store.commit(KEY, "w0", 0, {n: 0 for n in records}, records,
                                      b"R" * 2000) == Committed()
        finally:
            await store.close()
    asyncio.run(run())
    raw = _raw(redis_server.url)
    try:
        usage = {s: int(raw.memory_usage(KEY.prefix() + s, samples=0) or 0)
                 for s in ("rec", "ver", "meta", "w:w0")}
    finally:
        raw.close()
    n_tracks = len(beliefs) + len(persons)
    per_track = (usage["rec"] + usage["ver"] + usage["meta"]) / n_tracks
    payload = sum(len(v) for v in records.values()) / n_tracks
    with capsys.disabled():
        print(f"\nredis_bytes_per_track={per_track:.0f} (record bytes {payload:.0f}; "
              f"person record {len(records['person:p0'])} B, building "
              f"{len(records['building:b0'])} B; usage {usage})")
    assert per_track <= 4096


def test_pgg_tracks_continue_across_gateway_replicas(
        backend: tuple[str, Factory], walk: tuple[OsmMap, list[Window]]) -> None:
    """Windows without track ids (pgg's ByteTrack names them, its state a record of the
    recording): two gateway replicas on one store take turns, and also race over the
    whole recording; both end with the records of one clean in-memory pass."""
    from pgg.pipeline import Pipeline
    from pgg.stages import LocalGrounding

    osm_map, windows = walk
    bare = [w.model_copy(update={"frames": [f.model_copy(update={"detections": [
        d.model_copy(update={"track_id": None}) for d in f.detections]}) for f in w.frames]})
        for w in windows]
    key = key_for(bare[0])

    async def clean() -> dict[str, bytes]:
        pipeline = Pipeline(MemoryStore(), LocalGrounding(osm_map))
        for window in bare:
            await pipeline.submit(window)
        return await pipeline.store.tracks(key)

    expected = asyncio.run(clean())
    assert any(name.startswith("_tracker:") for name in expected)

    async def replicas(race: bool) -> dict[str, bytes]:
        async with _client(backend[1]) as a, _client(backend[1]) as b:
            await a.erase(key)
            one, two = (Pipeline(s, LocalGrounding(osm_map)) for s in (a, b))
            if race:
                async def replay(p: Pipeline) -> None:
                    for window in bare:
                        await p.submit(window)
                await asyncio.gather(replay(one), replay(two))
            else:
                for i, window in enumerate(bare):
                    await (one if i % 2 == 0 else two).submit(window)
            return await a.tracks(key)

    assert asyncio.run(replicas(race=False)) == expected
    assert asyncio.run(replicas(race=True)) == expected
