"""RecordingKey, MemoryStore TTLs, store_from_url, apply_window's edge cases and
apply_records on undecoded bytes.

The behaviour both stores share is tested once for both in
tests/integration/test_state_redis.py.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping, Sequence
from typing import Any

import pytest

from pgg.errors import Conflict, InvalidInput
from pgg.grounding.belief import TrackBelief
from pgg.grounding.config import AssociationConfig
from pgg.grounding.window import RecordingState
from pgg.schemas import Detection, Frame, Window
from pgg.state import MemoryStore, RecordingKey, apply_records, apply_window, store_from_url
from pgg.state.apply import window_stamp
from pgg.state.records import META, encode_state
from pgg.state.redis_store import RedisStore
from pgg.state.store import (
    CommitOutcome,
    Committed,
    Duplicate,
    Late,
    Snapshot,
    StateStore,
    VersionConflict,
)

KEY = RecordingKey("r", "rec")


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _window(robot: str = "r", recording: str = "rec", seq: int = 0) -> Window:
    frame = {"t_s": 0.0, "pose": {"lat_deg": 47.0, "lon_deg": 9.5, "alt_m": 0.0,
                                  "yaw_rad": 0.0}, "detections": []}
    return Window.model_validate({
        "robot_id": robot, "recording_id": recording, "window_id": f"w{seq}", "seq": seq,
        "t_start_s": 0.0, "t_end_s": 1.0, "frames": [frame],
        "camera": {"width_px": 10, "height_px": 10, "fx_px": 5.0, "fy_px": 5.0,
                   "cx_px": 5.0, "cy_px": 5.0}})


async def _count(state: RecordingState) -> tuple[bytes, RecordingState]:
    state.windows_applied += 1
    return b"ok", state


@pytest.mark.parametrize(("robot", "recording", "field"), [
    ("", "rec", "robot_id"),
    ("r", "", "recording_id"),
    ("r" * 129, "rec", "robot_id"),
    ("r{x}", "rec", "robot_id"),
    ("r", "a}", "recording_id"),
    ("fleet/7", "rec", "robot_id"),      # the REST paths could not name it
    ("r", "run/1", "recording_id"),
    ("r\n1", "rec", "robot_id"),         # control characters
    ("r", "a\x00", "recording_id"),
    ("a\x7fb", "rec", "robot_id"),        # DEL
    ("a\x85b", "rec", "robot_id"),        # C1: NEL
    ("r", "a\x9bb", "recording_id"),     # C1: CSI
    ("r", "\x80", "recording_id"),
    (".", "rec", "robot_id"),            # dot segments, resolved away by URL clients
    ("..", "rec", "robot_id"),
    ("r", ".", "recording_id"),
    ("r", "..", "recording_id"),
])
def test_recording_key_rejects_bad_ids(robot: str, recording: str, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        RecordingKey(robot, recording)
    assert info.value.field == field


@pytest.mark.parametrize("good", ["...", ".a", "a.", "a..b", "\xa0nbsp", "\u00a9", "\x7e"])
def test_recording_key_takes_dots_inside_and_printable_latin1(good: str) -> None:
    assert RecordingKey(good, good).robot_id == good


def test_prefix_is_a_hash_tag_and_ids_with_colons_stay_apart() -> None:
    assert RecordingKey("robot-1", "rec-7").prefix() == "pgg:{robot-1:rec-7}:"
    assert RecordingKey("a:b", "c").prefix() != RecordingKey("a", "b:c").prefix()
    assert RecordingKey("a%3Ab", "c").prefix() != RecordingKey("a:b", "c").prefix()
    assert RecordingKey("r" * 128, "x").prefix().startswith("pgg:{")


def test_memory_store_is_a_state_store() -> None:
    assert isinstance(MemoryStore(), StateStore)


def test_results_and_recordings_expire() -> None:
    clock = FakeClock()
    store = MemoryStore(result_ttl_s=10.0, recording_ttl_s=100.0, clock=clock)

    async def scenario() -> None:
        assert isinstance(await store.commit(KEY, "w0", 0, {"a": 0}, {"a": b"1"}, b"R0"),
                          Committed)
        clock.t += 9.0
        assert (await store.read(KEY, "w0", [])).cached_result == b"R0"
        clock.t += 2.0  # result gone: a replay is now merely late
        assert (await store.read(KEY, "w0", [])).cached_result is None
        assert await store.commit(KEY, "w0", 0, {"a": 1}, {}, b"R0") == Late(0)
        clock.t += 90.0  # 101 s after the commit: the recording is gone
        assert await store.tracks(KEY) == {}
        assert (await store.read(KEY, "w1", ["a"])).hwm_seq == -1

    asyncio.run(scenario())


def test_finish_shortens_but_never_extends() -> None:
    clock = FakeClock()
    store = MemoryStore(result_ttl_s=50.0, recording_ttl_s=100.0, clock=clock)

    async def scenario() -> None:
        await store.commit(KEY, "w0", 0, {"a": 0}, {"a": b"1"}, b"R0")
        await store.finish(KEY, 200.0)  # longer than what is left: no change
        await store.finish(KEY, 5.0)
        clock.t += 4.0
        assert await store.tracks(KEY) == {"a": b"1"}
        clock.t += 2.0
        assert await store.tracks(KEY) == {}
        await store.finish(RecordingKey("x", "y"), 1.0)  # unknown: no error

    asyncio.run(scenario())


def test_commit_argument_checks() -> None:
    store = MemoryStore()
    with pytest.raises(ValueError, match="without an expected version"):
        asyncio.run(store.commit(KEY, "w", 0, {}, {"a": b""}, b""))
    with pytest.raises(ValueError, match="seq"):
        asyncio.run(store.commit(KEY, "w", -1, {}, {}, b""))


def test_store_from_url() -> None:
    assert isinstance(store_from_url(None), MemoryStore)
    assert isinstance(store_from_url(""), MemoryStore)
    assert isinstance(store_from_url("memory://"), MemoryStore)
    redis_store = store_from_url("redis://127.0.0.1:1/0")  # constructing does not connect
    assert isinstance(redis_store, RedisStore)
    asyncio.run(redis_store.close())
    with pytest.raises(InvalidInput) as info:
        store_from_url("http://user:secret@host")
    assert info.value.field == "redis_url" and "secret" not in str(info.value)


def test_apply_window_rejects_a_window_of_another_recording() -> None:
    with pytest.raises(InvalidInput) as info:
        asyncio.run(apply_window(MemoryStore(), KEY, _window(recording="other"), _count, []))
    assert info.value.field == "recording_id"


def test_apply_window_names_a_bad_robot_id() -> None:
    with pytest.raises(InvalidInput) as info:
        asyncio.run(apply_window(MemoryStore(), KEY, _window(robot="r{1}"), _count, []))
    assert info.value.field == "robot_id"


class AlwaysConflicting(MemoryStore):
    """Every commit loses the race."""

    def __init__(self) -> None:
        super().__init__()
        self.attempts = 0

    async def commit(self, key: RecordingKey, window_id: str, seq: int,
                     versions: Mapping[str, int], records: Mapping[str, bytes],
                     result: bytes) -> CommitOutcome:
        self.attempts += 1
        return VersionConflict(("_meta",))


def test_apply_window_gives_up_with_conflict_after_max_retries() -> None:
    store = AlwaysConflicting()
    with pytest.raises(Conflict, match="3 attempts"):
        asyncio.run(apply_window(store, KEY, _window(), _count, [], max_retries=2))
    assert store.attempts == 3


def test_apply_window_reads_records_it_did_not_ask_for_after_a_conflict() -> None:
    """A track created by ``ground`` but missing from ``names`` is read on the retry."""
    store = MemoryStore()
    reads: list[Sequence[str]] = []
    original = store.read

    async def spy(key: RecordingKey, window_id: str, names: Sequence[str]) -> Snapshot:
        reads.append(list(names))
        return await original(key, window_id, names)

    store.read = spy  # type: ignore[method-assign]

    prior = TrackBelief.new(AssociationConfig.default())
    seen: list[bool] = []

    async def adds_track(state: RecordingState) -> tuple[bytes, RecordingState]:
        seen.append("building:b" in state.beliefs)
        state.beliefs.setdefault("building:b", prior)
        state.windows_applied += 1
        return b"ok", state

    async def scenario() -> Any:
        # As a window would have stored it: every commit writes "_meta" too.
        await store.commit(KEY, "w-pre", 0, {"building:b": 0, META: 0},
                           {"building:b": prior.to_bytes(),
                            META: encode_state(RecordingState())[META]}, b"")
        return await apply_window(store, KEY, _window(seq=1), adds_track, [])

    assert asyncio.run(scenario()) == (b"ok", False)
    assert reads == [["_meta"], ["_meta", "building:b"]]
    assert seen == [False, True]


def test_duplicate_outcome_from_commit_is_returned_as_duplicate() -> None:
    class Raced(MemoryStore):
        async def commit(self, *args: Any, **kwargs: Any) -> CommitOutcome:
            return Duplicate(b"theirs")

    assert asyncio.run(apply_window(Raced(), KEY, _window(), _count, [])) == (b"theirs", True)


def test_apply_records_passes_the_bytes_through_and_commits_only_changed_ones() -> None:
    """``ground`` and ``more`` see the stored bytes as read; the bytes ``ground``
    returns are stored as they are, those equal to the stored ones not rewritten."""
    store = MemoryStore()
    seen: list[dict[str, bytes]] = []
    asked: list[dict[str, bytes]] = []

    async def step(records: Mapping[str, bytes]) -> tuple[bytes, Mapping[str, bytes]]:
        seen.append(dict(records))
        n = len(seen)
        return f"r{n}".encode(), {**records, "_meta": bytes([n]) * 20, "building:b": b"\x07",
                                  f"path:p{n}": b"\x01\x02"}

    def more(records: Mapping[str, bytes]) -> list[str]:
        asked.append(dict(records))
        return ["path:p1"] if "building:b" in records else []

    async def scenario() -> tuple[Any, ...]:
        first = await apply_records(store, KEY, _window(seq=0), step, ["building:b"], more=more)
        second = await apply_records(store, KEY, _window(seq=1), step, ["building:b"],
                                     more=more)
        again = await apply_records(store, KEY, _window(seq=1), step, ["building:b"])
        snap = await store.read(KEY, "w-next", ["_meta", "building:b", "path:p1", "path:p2"])
        return first, second, again, snap

    first, second, again, snap = asyncio.run(scenario())
    assert (first, second, again) == ((b"r1", False), (b"r2", False), (b"r2", True))
    assert seen == [{}, {"_meta": b"\x01" * 20, "building:b": b"\x07", "path:p1": b"\x01\x02"}]
    assert asked == [{}, {"_meta": b"\x01" * 20, "building:b": b"\x07"}, seen[1]]
    assert snap.tracks == {"_meta": b"\x02" * 20, "building:b": b"\x07",
                           "path:p1": b"\x01\x02", "path:p2": b"\x01\x02"}
    # Written once each: "building:b" and "path:p1" came back unchanged the second time.
    assert snap.versions == {"_meta": 2, "building:b": 1, "path:p1": 1, "path:p2": 1}


def test_a_retry_with_other_detections_gets_the_stored_result() -> None:
    """Same ``window_id``, ``seq`` and frame times: the same window (a detector re-run)."""
    store = MemoryStore()
    window = _window(seq=2)
    frame = window.frames[0].model_copy(update={"detections": [Detection(
        label="car", bbox_xyxy_px=(1.0, 1.0, 4.0, 4.0), depth_m=5.0)]})
    retry = window.model_copy(update={"frames": [frame]})

    async def scenario() -> tuple[Any, Any]:
        first = await apply_window(store, KEY, window, _count, [])
        return first, await apply_window(store, KEY, retry, _count, [])

    assert asyncio.run(scenario()) == ((b"ok", False), (b"ok", True))


@pytest.mark.parametrize(("update", "reason"), [
    ({"seq": 5}, "seq 2, not 5"),
    ({"t_end_s": 2.0}, "other frame times or time span"),
    ({"frames": [Frame.model_validate({"t_s": 0.5, "pose": {"lat_deg": 47.0,
                                                             "lon_deg": 9.5}})]},
     "other frame times or time span"),
])
def test_an_applied_window_id_on_another_window_is_a_conflict(update: dict[str, Any],
                                                              reason: str) -> None:
    """A robot that restarted its window counter must not be handed old results."""
    store = MemoryStore()
    window = _window(seq=2)
    other = window.model_copy(update=update)

    async def scenario() -> None:
        await apply_window(store, KEY, window, _count, [])
        await apply_window(store, KEY, other, _count, [])

    with pytest.raises(Conflict) as info:
        asyncio.run(scenario())
    assert f"window_id 'w2' was applied already to another window ({reason})" \
        in info.value.message
    # nothing stored was touched: the first window's result still answers its retries
    assert asyncio.run(apply_window(store, KEY, window, _count, [])) == (b"ok", True)


def test_a_raced_duplicate_is_checked_like_a_stored_one() -> None:
    """The commit that finds the window applied (a racing gateway) checks the stamp too."""
    class Raced(MemoryStore):
        async def commit(self, *args: Any, **kwargs: Any) -> CommitOutcome:
            return Duplicate(window_stamp(_window(seq=0)) + b"theirs")

    assert asyncio.run(apply_window(Raced(), KEY, _window(seq=0), _count, [])) \
        == (b"theirs", True)
    with pytest.raises(Conflict, match="seq 0, not 1"):
        asyncio.run(apply_window(Raced(), KEY, _window(seq=1), _count, []))
