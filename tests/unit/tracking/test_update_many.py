"""Several ByteTrack trackers on one frame in one call (``update_many``): each
tracker's result is its own ``update``'s, on real MOT15 detections split into
independent streams that are updated on different frames, at exact cost limits,
plus the bad paths. (``update`` itself, one tracker, is pinned to motmetrics'
MOT15 figures in test_mot_tud_campus.py.)"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pgg.errors import Conflict, InvalidInput
from pgg.tracking import ByteTrackConfig, TrackerState, read_mot, update, update_many

MOT = Path(__file__).resolve().parents[2] / "data" / "mot"
FPS = 25.0  # MOT15 TUD


def _streams(name: str, n: int) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """The sequence's detections dealt into ``n`` streams by detection index (each
    stream a sparser, harder sequence of the same scene), frame by frame."""
    seq = read_mot(MOT / f"{name}-det.txt")
    frames = np.unique(seq.frame)
    out: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(n)]
    for f in frames:
        rows = np.flatnonzero(seq.frame == f)
        for g in range(n):
            mine = rows[g::n]
            out[g].append((seq.boxes[mine], seq.scores[mine]))
    return out


def _skips(g: int, k: int) -> bool:
    """Stream g skips some frames: 1 every third, 2 a run of 30 (past the
    25-frame buffer at 25 fps, so its tracks are dropped in the gap)."""
    return (g == 1 and k % 3 == 2) or (g == 2 and 20 <= k < 50)


@pytest.mark.parametrize("name", ["TUD-Campus", "TUD-Stadtmitte"])
def test_joint_update_is_each_trackers_own(name: str) -> None:
    cfg = ByteTrackConfig(frame_rate=FPS)
    streams = _streams(name, 3)
    alone = [TrackerState.empty() for _ in streams]
    joint = [TrackerState.empty() for _ in streams]
    n_frames = len(streams[0])
    reported = offered = 0
    for k in range(n_frames):
        t = (k + 1) / FPS
        step = [g for g in range(len(streams)) if not _skips(g, k)]
        want = []
        for g in step:
            alone[g], ids = update(alone[g], *streams[g][k], t, cfg)
            want.append(ids)
        got_states, got_ids = update_many([joint[g] for g in step],
                                          [streams[g][k][0] for g in step],
                                          [streams[g][k][1] for g in step], t, cfg)
        for g, state, ids, expect in zip(step, got_states, got_ids, want, strict=True):
            joint[g] = state
            assert np.array_equal(ids, expect), f"frame {k + 1}, stream {g}"
            reported += int((ids >= 0).sum())
            offered += len(ids)
    for g in range(len(streams)):
        assert joint[g] == alone[g], f"stream {g}"
    # the streams are tracked for real: ids are reported, and each stream numbers
    # its own tracks from 1
    assert reported > offered / 3
    assert all(s.next_id > 5 for s in joint)
    assert all(int(s.ids.min()) >= 1 for s in joint if len(s))


def test_streams_with_no_detections_on_a_frame_age_their_tracks() -> None:
    cfg = ByteTrackConfig(frame_rate=FPS)
    a = [[100.0, 100.0, 140.0, 200.0]]
    b = [[400.0, 120.0, 450.0, 240.0]]
    alone = [TrackerState.empty(), TrackerState.empty()]
    joint = [TrackerState.empty(), TrackerState.empty()]
    for k in range(1, 40):
        frame = [(a if k < 10 else [], [0.9] if k < 10 else []), (b, [0.9])]
        for g in range(2):
            alone[g], _ = update(alone[g], np.array(frame[g][0]).reshape(-1, 4),
                                 frame[g][1], k / FPS, cfg)
        joint, _ = update_many(joint, [np.array(f[0]).reshape(-1, 4) for f in frame],
                               [f[1] for f in frame], k / FPS, cfg)
    assert joint == alone
    assert len(joint[0]) == 0 and len(joint[1]) == 1  # a's track outlived the buffer


def test_pairs_at_exactly_the_cost_limit_match_as_with_one_tracker() -> None:
    """A pair whose cost equals the limit is a match for its tracker alone; another
    tracker's tracks and detections in the same call must not take it away."""
    # match_thresh 1.0 (a valid limit): a detection overlapping no track costs 1.0
    cfg = ByteTrackConfig(match_thresh=1.0)
    empty = TrackerState.empty()
    a, _ = update(empty, [[0, 0, 10, 10], [50, 0, 60, 10]], [0.9, 0.9], 0.0, cfg)
    b, _ = update(empty, [[0, 0, 10, 10]], [0.9], 0.0, cfg)
    far = [[300.0, 300.0, 310.0, 310.0]]
    want = [update(a, far, [0.9], 1 / 30, cfg), update(b, far, [0.9], 1 / 30, cfg)]
    got_states, got_ids = update_many([a, b], [far, far], [[0.9], [0.9]], 1 / 30, cfg)
    assert [ids.tolist() for ids in got_ids] == [w[1].tolist() for w in want] == [[1], [1]]
    assert all(g == w[0] for g, w in zip(got_states, want, strict=True))
    # default limits, integer boxes: the unconfirmed stage's 1 - IoU * 0.97 is 0.7
    # exactly for tracker a's only pair
    def unconfirmed(boxes: list[list[float]]) -> TrackerState:
        state, _ = update(TrackerState.empty(), np.zeros((0, 4)), [], 0.0)
        return update(state, boxes, [0.9] * len(boxes), 1 / 30)[0]

    a = unconfirmed([[20, 19, 37, 36]])
    b = unconfirmed([[300, 300, 340, 380], [500, 300, 540, 380]])
    box_a, box_b = [[4.0, 14.0, 34.0, 34.0]], [[301.0, 301.0, 341.0, 381.0]]
    want = [update(b, box_b, [0.9], 2 / 30), update(a, box_a, [0.97], 2 / 30)]
    got_states, got_ids = update_many([b, a], [box_b, box_a], [[0.9], [0.97]], 2 / 30)
    assert [ids.tolist() for ids in got_ids] == [w[1].tolist() for w in want] == [[1], [1]]
    assert all(g == w[0] for g, w in zip(got_states, want, strict=True))


def test_a_numpy_frame_count_is_a_frame_count() -> None:
    state, _ = update(TrackerState.empty(), [[0.0, 0.0, 10.0, 10.0]], [0.9], 0.0)
    state = dataclasses.replace(state, frame=np.int64(state.frame))
    again, ids = update(state, [[0.0, 0.0, 10.0, 10.0]], [0.9], 1 / 30)
    assert ids.tolist() == [1] and again.frame == 2


def test_a_bad_box_names_its_tracker_and_row() -> None:
    states = [TrackerState.empty(), TrackerState.empty()]
    good = [[0.0, 0.0, 10.0, 10.0]]
    with pytest.raises(InvalidInput) as err:
        update_many(states, [good, [[0.0, 0.0, 10.0, 10.0], [5.0, 5.0, 1.0, 9.0]]],
                    [[0.9], [0.9, 0.9]], 0.1)
    assert err.value.field == "[1].boxes[1]"
    with pytest.raises(InvalidInput) as err:
        update_many(states, [good, good], [[1.5], [0.9]], 0.1)
    assert err.value.field == "[0].scores[0]"
    with pytest.raises(InvalidInput) as err:
        update_many(states, [good, [[1.0, 2.0]]], [[0.9], [0.9]], 0.1)
    assert err.value.field == "[1].boxes"
    with pytest.raises(InvalidInput) as err:
        update_many(states, [good], [[0.9]], 0.1)
    assert err.value.field == "boxes" and "one per tracker" in err.value.reason
    # one tracker: named as update names it
    with pytest.raises(InvalidInput) as err:
        update_many(states[:1], [[[5.0, 5.0, 1.0, 9.0]]], [[0.9]], 0.1)
    assert err.value.field == "boxes[0]"


def test_a_frame_time_behind_any_tracker_is_a_conflict() -> None:
    box = [[0.0, 0.0, 10.0, 10.0]]
    ahead, _ = update(TrackerState.empty(), box, [0.9], 2.0)
    with pytest.raises(Conflict):
        update_many([TrackerState.empty(), ahead], [box, box], [[0.9], [0.9]], 1.0)


def test_no_trackers() -> None:
    assert update_many([], [], [], 0.1) == ([], [])
