"""Detections without track ids: pgg's ByteTrack names them, and the tracks continue across
windows through the stored records (in memory and through a state store)."""

from __future__ import annotations

import asyncio
import itertools
from collections import Counter
from typing import Any

import pytest

from pgg.errors import InvalidInput
from pgg.grounding.window import (
    TRACK_PREFIX,
    TRACKER_PREFIX,
    GroundingConfig,
    RecordingState,
    ground_window,
    touched_tracks,
    track_window,
    tracker_tracks,
)
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.pipeline import Pipeline
from pgg.schemas import Window, parse_window
from pgg.sim.walk import WalkConfig, walk_windows
from pgg.stages import LocalGrounding
from pgg.state import MemoryStore, RecordingKey
from pgg.state.records import decode_state, encode_state
from pgg.tracking import ByteTrackConfig, TrackerState, update


@pytest.fixture(scope="module")
def osm_map() -> OsmMap:
    return load_map(BUNDLED_MAP)


def _strip_ids(window: Window) -> Window:
    frames = [f.model_copy(update={"detections": [d.model_copy(update={"track_id": None})
                                                  for d in f.detections]})
              for f in window.frames]
    return window.model_copy(update={"frames": frames})


@pytest.fixture(scope="module")
def walk(osm_map: OsmMap) -> tuple[list[Window], list[Window]]:
    windows, _ = walk_windows(osm_map, WalkConfig(seed=3, n_windows=4))
    return windows, [_strip_ids(w) for w in windows]


def _person_box_window(times: list[float], boxes: list[list[float]]) -> Window:
    return parse_window({
        "robot_id": "r", "recording_id": "rec", "window_id": f"rec/{times[0]}", "seq": 0,
        "t_start_s": times[0], "t_end_s": times[-1],
        "camera": {"width_px": 1000, "height_px": 800, "fx_px": 800.0, "fy_px": 800.0,
                   "cx_px": 500.0, "cy_px": 400.0},
        "frames": [{"t_s": t, "pose": {"lat_deg": 47.14, "lon_deg": 9.52},
                    "detections": [{"label": "person", "score": 0.9, "bbox_xyxy_px": box,
                                    "depth_m": 8.0}]}
                   for t, box in zip(times, boxes, strict=True)]})


def test_a_box_moving_smoothly_keeps_one_id_across_windows() -> None:
    cfg = ByteTrackConfig(frame_rate=20.0)
    boxes = [[400.0 + 3 * i, 300.0, 450.0 + 3 * i, 420.0] for i in range(12)]
    first = _person_box_window([0.05 * i for i in range(6)], boxes[:6])
    second = _person_box_window([0.05 * i for i in range(6, 12)], boxes[6:])
    tracked, trackers, dropped = track_window(first, {}, cfg)
    # The recording's first frame confirms its tracks at once (ByteTrack's frame 1).
    assert dropped == 0
    ids = {d.track_id for f in tracked.frames for d in f.detections}
    assert ids == {f"{TRACK_PREFIX}1"}
    tracked2, trackers2, dropped2 = track_window(second, trackers, cfg)
    assert dropped2 == 0
    assert {d.track_id for f in tracked2.frames for d in f.detections} == ids
    assert trackers2["person"].frame == 12


def test_a_new_object_is_dropped_until_its_track_is_confirmed() -> None:
    cfg = ByteTrackConfig(frame_rate=20.0)
    start = _person_box_window([0.0], [[100.0, 100.0, 150.0, 220.0]])
    _, trackers, _ = track_window(start, {}, cfg)
    later = _person_box_window([0.05, 0.10], [[700.0, 300.0, 750.0, 420.0]] * 2)
    tracked, _, dropped = track_window(later, trackers, cfg)
    assert dropped == 1  # born on its first frame, reported from its second
    assert [len(f.detections) for f in tracked.frames] == [0, 1]


def test_ids_the_robot_sent_pass_unchanged(walk: tuple[list[Window], list[Window]]) -> None:
    windows, _ = walk
    tracked, trackers, dropped = track_window(windows[0], {}, ByteTrackConfig())
    assert tracked == windows[0] and trackers == {} and dropped == 0
    assert track_window(_strip_ids(windows[0]), {}, None)[0] == _strip_ids(windows[0])


def test_a_clock_going_backwards_names_the_frame() -> None:
    cfg = ByteTrackConfig(frame_rate=20.0)
    _, trackers, _ = track_window(_person_box_window([5.0], [[1, 1, 50, 90]]), {}, cfg)
    with pytest.raises(InvalidInput) as err:
        track_window(_person_box_window([4.0], [[1, 1, 50, 90]]), trackers, cfg)
    assert err.value.field == "frames[0].t_s"


def test_each_label_is_tracked_as_if_alone(walk: tuple[list[Window], list[Window]]) -> None:
    """A frame's labels are tracked in one joint update; every detection gets the id
    that its label's tracker gives it when it sees only that label's detections."""
    _, stripped = walk
    cfg = ByteTrackConfig(frame_rate=20.0)
    trackers: dict[str, TrackerState] = {}
    alone: dict[str, TrackerState] = {}
    labels: set[str] = set()
    for window in stripped:
        tracked, trackers, _ = track_window(window, trackers, cfg)
        got = [d.track_id for f in tracked.frames for d in f.detections]
        # (frame, detection, its label) in window order; each label's own stream of
        # frames through its own tracker
        rows = [(k, i, d.label) for k, f in enumerate(window.frames)
                for i, d in enumerate(f.detections)]
        ids: dict[tuple[int, int], int] = {}
        labels.update(label for _, _, label in rows)
        for label, state in {lab: alone.get(lab, TrackerState.empty())
                             for _, _, lab in rows}.items():
            for k, of_frame in itertools.groupby((r for r in rows if r[2] == label),
                                                 key=lambda r: r[0]):
                mine = [window.frames[k].detections[i] for _, i, _ in of_frame]
                state, assigned = update(state, [d.bbox_xyxy_px for d in mine],
                                         [d.score for d in mine], window.frames[k].t_s, cfg)
                at = [i for i, d in enumerate(window.frames[k].detections) if d.label == label]
                ids.update(((k, i), tid) for i, tid in zip(at, assigned.tolist(), strict=True))
            alone[label] = state
        want = [f"{TRACK_PREFIX}{ids[(k, i)]}" for k, i, _ in rows if ids[(k, i)] >= 0]
        assert got == want
    assert len(labels) >= 3
    assert all(trackers[label] == alone[label] for label in labels)


def test_untracked_walk_grounds_like_the_tracked_one(
        osm_map: OsmMap, walk: tuple[list[Window], list[Window]]) -> None:
    """ByteTrack on the simulated boxes recovers the scene: the same OSM elements are
    named as with the simulator's own track ids, and person tracks span windows."""
    windows, stripped = walk
    with_ids, without_ids = RecordingState(), RecordingState()
    named_with: Counter[str] = Counter()
    named_without: Counter[str] = Counter()
    for window, bare in zip(windows, stripped, strict=True):
        a, with_ids = ground_window(osm_map, window, with_ids)
        b, without_ids = ground_window(osm_map, bare, without_ids)
        named_with.update(f.osm_id for f in a.facts if f.kind == "building" and f.osm_id)
        named_without.update(f.osm_id for f in b.facts if f.kind == "building" and f.osm_id)
        assert all(f.track_id.startswith(TRACK_PREFIX) for f in b.facts
                   if f.kind in ("building", "path") and f.track_id != "robot")
    assert set(named_without) == set(named_with)
    assert set(without_ids.trackers) >= {"building", "person"}
    longest = max(len(t.t_s) for t in without_ids.persons.values())
    assert longest > len(windows[0].frames)  # a person track continued into a later window


def test_tracker_records_round_trip_and_name_the_live_tracks(
        osm_map: OsmMap, walk: tuple[list[Window], list[Window]]) -> None:
    _, stripped = walk
    _, state = ground_window(osm_map, stripped[0], RecordingState())
    records = encode_state(state)
    assert f"{TRACKER_PREFIX}person" in records
    back = decode_state(records)
    assert back.trackers["person"] == state.trackers["person"]
    assert f"{TRACKER_PREFIX}person" in touched_tracks(stripped[1])
    live = tracker_tracks(stripped[1], back)
    assert live and all(name.split(":", 1)[1].startswith(TRACK_PREFIX) for name in live)
    assert {n for n in live if n.startswith("person:")} == {
        f"person:{TRACK_PREFIX}{i}" for i in state.trackers["person"].ids.tolist()}
    assert tracker_tracks(stripped[1], back, GroundingConfig(tracking=None)) == []


def test_the_store_path_reads_the_tracks_the_trackers_continue(
        osm_map: OsmMap, walk: tuple[list[Window], list[Window]]) -> None:
    """Through a state store that loads only what a window names, the facts equal the
    in-memory fold: the tracks a stored tracker continues are read before computing."""
    _, stripped = walk

    commits = 0

    class CountingStore(MemoryStore):
        async def commit(self, *args: Any, **kw: Any) -> Any:
            nonlocal commits
            commits += 1
            return await super().commit(*args, **kw)

    async def run() -> list[list[object]]:
        pipeline = Pipeline(CountingStore(), LocalGrounding(osm_map))
        out = []
        for window in stripped:
            out.append((await pipeline.process(window)).facts)
        key = RecordingKey(stripped[0].robot_id, stripped[0].recording_id)
        state = decode_state(await pipeline.store.tracks(key))
        out.append([state.windows_applied])
        return out

    got = asyncio.run(run())
    state = RecordingState()
    for window, facts in zip(stripped, got, strict=False):
        expected, state = ground_window(osm_map, window, state)
        assert facts == expected.facts
    assert got[-1] == [len(stripped)]
    assert commits == len(stripped)  # read right the first time: no version conflict


def test_touched_tracks_by_hand() -> None:
    """The state keys a window reads, from a window whose detections mix every case."""
    def det(label: str, track: str | None) -> dict[str, Any]:
        return {"label": label, "bbox_xyxy_px": [10.0, 10.0, 50.0, 90.0], "depth_m": 9.0,
                "track_id": track}

    def window(dets: list[list[dict[str, Any]]]) -> Window:
        return parse_window({
            "robot_id": "r", "recording_id": "rec", "window_id": "rec/0", "seq": 0,
            "t_start_s": 0.0, "t_end_s": 0.1 * (len(dets) - 1),
            "camera": {"width_px": 1000, "height_px": 800, "fx_px": 800.0, "fy_px": 800.0,
                       "cx_px": 500.0, "cy_px": 400.0},
            "frames": [{"t_s": 0.1 * i, "pose": {"lat_deg": 47.14, "lon_deg": 9.52},
                        "detections": d} for i, d in enumerate(dets)]})

    mixed = window([[det("building", "b1"), det("car", "c1"), det("path", None)],
                    [det("building", "b1"), det("person", "p7"), det("car", None)],
                    []])
    assert touched_tracks(mixed) == sorted([
        "building:b1", "person:p7", "_gallery", f"{TRACKER_PREFIX}car",
        f"{TRACKER_PREFIX}path", "path:robot"])  # cars keep no state; own path on
    off = GroundingConfig(tracking=None)
    assert touched_tracks(mixed, off) == ["_gallery", "building:b1", "path:robot",
                                          "person:p7"]
    # an id-less person still reads the gallery (re-ID) and its tracker
    lone = window([[det("person", None)]])
    assert touched_tracks(lone) == sorted(["_gallery", f"{TRACKER_PREFIX}person", "path:robot"])
    assert touched_tracks(window([[]])) == ["path:robot"]
