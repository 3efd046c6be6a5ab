"""pgg's ByteTrack on hand-worked scenes: crossing, low-score rescue, lost and found,
state round trips, frame-rate aware buffer, bad inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pgg.errors import Conflict, InvalidInput
from pgg.tracking import LOST, TRACKED, ByteTrackConfig, TrackerState, read_mot, update

MOT = Path(__file__).resolve().parents[2] / "data" / "mot"
FPS = 30.0


def box(cx: float, cy: float, w: float = 40.0, h: float = 100.0) -> list[float]:
    return [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]


def run(frames: list[tuple[list[list[float]], list[float]]],
        config: ByteTrackConfig | None = None, start: int = 1
        ) -> tuple[TrackerState, list[list[int]]]:
    state, out = TrackerState.empty(), []
    for k, (b, s) in enumerate(frames, start=start):
        state, ids = update(state, np.array(b).reshape(-1, 4), np.array(s), k / FPS, config)
        out.append(ids.tolist())
    return state, out


def test_two_boxes_crossing_keep_their_ids() -> None:
    # A walks right, B walks left, 8 px/frame each; they overlap for ~10 frames
    # (IoU up to 0.8 at frame 13). Detections come in alternating order.
    frames = []
    for k in range(26):
        a, b = box(100.0 + 8 * k, 200.0), box(300.0 - 8 * k, 205.0)
        frames.append(([a, b], [0.9, 0.9]) if k % 2 else ([b, a], [0.9, 0.9]))
    _, out = run(frames)
    # frame 1 (k=0) is [B, A]: ids are given in detection order, B=1, A=2
    for k, ids in enumerate(out):
        assert ids == ([2, 1] if k % 2 else [1, 2]), f"frame {k + 1}: {ids}"


def test_low_score_box_rescues_a_track() -> None:
    high = [([box(100.0 + 2 * k, 200.0)], [0.9]) for k in range(5)]
    dip = [([box(110.0, 200.0)], [0.3])]  # occluded: the detector is unsure
    after = [([box(112.0, 200.0)], [0.9])]
    state, out = run(high + dip + after)
    assert out == [[1]] * 7  # the 0.3 box kept track 1 alive in stage 2
    assert state.tracklet_len.tolist() == [6]  # matched on every frame after birth
    # without the second stage (low_thresh above the dip) the track is lost that frame
    cfg = ByteTrackConfig(low_thresh=0.4)
    _, out = run(high + dip + after, cfg)
    assert out[5] == [-1] and out[6] == [1]


def test_low_score_box_never_starts_a_track() -> None:
    _, out = run([([box(100.0, 200.0)], [0.3])] * 4)
    assert out == [[-1]] * 4


def test_lost_track_recovered_within_buffer_and_dropped_after() -> None:
    seen = [([box(100.0, 200.0)], [0.9])] * 5
    # 20 frames unseen < 30-frame buffer at 30 fps
    gap: list[tuple[list[list[float]], list[float]]] = [([], [])] * 20
    back = [([box(101.0, 200.0)], [0.9])] * 2
    state, out = run(seen + gap + back)
    assert out[-2:] == [[1], [1]] and state.ids.tolist() == [1]
    # a gap past the buffer (35 frames): the track is removed, the box is a new track
    state, out = run(seen + [([], [])] * 35 + back)
    assert out[-2:] == [[-1], [2]] and state.ids.tolist() == [2]


def test_buffer_scales_with_frame_rate_and_time_gaps_count_frames() -> None:
    cfg = ByteTrackConfig(frame_rate=10.0)  # buffer = 10 / 30 * 30 = 10 frames = 1 s
    assert cfg.max_time_lost == 10
    state = TrackerState.empty()
    for k in range(1, 4):
        state, ids = update(state, [box(100.0, 200.0)], [0.9], k / 10.0, cfg)
    assert ids.tolist() == [1]
    state, _ = update(state, np.empty((0, 4)), np.empty(0), 0.4, cfg)
    assert state.status.tolist() == [LOST] and state.frame == 4
    # next frame 1.1 s later = 11 frames: 12 frames since the last match > 10, removed
    state, ids = update(state, [box(100.0, 200.0)], [0.9], 1.5, cfg)
    assert state.frame == 15 and ids.tolist() == [-1] and state.ids.tolist() == [2]


def _campus() -> list[tuple[np.ndarray, np.ndarray]]:
    det = read_mot(MOT / "TUD-Campus-det.txt")
    return [(det.boxes[sl], det.scores[sl]) for sl in det.frame_slices()]


def test_state_round_trip_at_every_frame_equals_one_pass() -> None:
    frames, cfg = _campus(), ByteTrackConfig(frame_rate=25.0)
    one, restored = TrackerState.empty(), TrackerState.empty()
    for k, (b, s) in enumerate(frames, start=1):
        one, ids_one = update(one, b, s, k / 25.0, cfg)
        restored, ids_rt = update(TrackerState.from_bytes(restored.to_bytes()), b, s,
                                  k / 25.0, cfg)
        assert np.array_equal(ids_one, ids_rt), f"frame {k}"
        assert restored == one
    assert len(one) > 0 and one.next_id > 5


@pytest.mark.parametrize("split", [1, 2, 17, 40, 70])
def test_split_anywhere_in_a_sequence(split: int) -> None:
    frames, cfg = _campus(), ByteTrackConfig(frame_rate=25.0)
    state, whole = TrackerState.empty(), []
    for k, (b, s) in enumerate(frames, start=1):
        state, ids = update(state, b, s, k / 25.0, cfg)
        whole.append(ids)
    first, parts = TrackerState.empty(), []
    for k, (b, s) in enumerate(frames[:split], start=1):
        first, ids = update(first, b, s, k / 25.0, cfg)
        parts.append(ids)
    blob = first.to_bytes()
    assert len(blob) == 32 + 394 * len(first)
    second = TrackerState.from_bytes(blob)
    for k, (b, s) in enumerate(frames[split:], start=split + 1):
        second, ids = update(second, b, s, k / 25.0, cfg)
        parts.append(ids)
    assert all(np.array_equal(a, b) for a, b in zip(whole, parts, strict=True))
    assert second == state


def test_empty_state_round_trip_and_reported_tracks() -> None:
    empty = TrackerState.empty()
    assert TrackerState.from_bytes(empty.to_bytes()) == empty
    state, ids = update(empty, [box(100.0, 200.0)], [0.9], 0.0)
    assert ids.tolist() == [1] and state.reported.tolist() == [True]
    assert state.status.tolist() == [TRACKED]
    np.testing.assert_allclose(state.boxes(), [box(100.0, 200.0)])
    # on a later frame a newborn track is reported only from its second match
    state, ids = update(state, [box(100.0, 200.0), box(400.0, 200.0)], [0.9, 0.9], 0.1)
    assert ids.tolist() == [1, -1]
    state, ids = update(state, [box(100.0, 200.0), box(400.0, 200.0)], [0.9, 0.9], 0.2)
    assert ids.tolist() == [1, 2]


@pytest.mark.parametrize(("boxes", "scores", "field"), [
    ([[0, 0, 10]], [0.9], "boxes"),
    ([[0, 0, 10, 10]], [0.9, 0.8], "scores"),
    ([[0, 0, 10, 10], [0, 0, np.nan, 10]], [0.9, 0.9], "boxes[1]"),
    ([[10, 0, 0, 10]], [0.9], "boxes[0]"),
    ([[0, 10, 10, 10]], [0.9], "boxes[0]"),
    ([[0, 0, 10, 10]], [1.5], "scores[0]"),
    ([[0, 0, 10, 10]], [np.nan], "scores[0]"),
    ("abc", [0.9], "boxes"),
])
def test_bad_detections_name_the_field(boxes: object, scores: object, field: str) -> None:
    with pytest.raises(InvalidInput) as err:
        update(TrackerState.empty(), boxes, scores, 0.0)  # type: ignore[arg-type]
    assert err.value.field == field


def test_bad_frame_times() -> None:
    with pytest.raises(InvalidInput) as err:
        update(TrackerState.empty(), [], [], float("nan"))
    assert err.value.field == "frame_t"
    state, _ = update(TrackerState.empty(), [], [], 1.0)
    with pytest.raises(Conflict, match="frame_t"):
        update(state, [], [], 1.0)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"track_thresh": 1.5}, "track_thresh"),
    ({"low_thresh": 0.7}, "low_thresh"),
    ({"frame_rate": 0.0}, "frame_rate"),
    ({"track_buffer": -1}, "track_buffer"),
    ({"new_track_thresh": float("nan")}, "new_track_thresh"),
    ({"match_thresh": -0.1}, "match_thresh"),
])
def test_bad_config(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(InvalidInput) as err:
        ByteTrackConfig(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == field


def test_corrupt_state_bytes() -> None:
    state, _ = update(TrackerState.empty(), [box(100.0, 200.0)], [0.9], 0.0)
    blob = state.to_bytes()
    for bad in (blob[:10], blob[:-1], b"\x02" + blob[1:]):
        with pytest.raises(InvalidInput) as err:
            TrackerState.from_bytes(bad)
        assert err.value.field == "tracker_state"


def test_state_checks_its_arrays() -> None:
    empty = TrackerState.empty()
    with pytest.raises(InvalidInput) as err:
        TrackerState(np.array([1], np.int64), empty.x, empty.P, empty.status,
                     empty.activated, empty.start_frame, empty.end_frame,
                     empty.tracklet_len, empty.score, next_id=2)
    assert err.value.field == "tracker_state.x"


def test_low_score_box_refinds_a_lost_track() -> None:
    # seen, unseen for 3 frames (lost), back at a low score first: with rescue_lost
    # (the default) the weak box re-finds track 1; in the reference it is ignored
    # and the object is a new track once it scores high again
    seen = [([box(100.0, 200.0)], [0.9])] * 5
    gap: list[tuple[list[list[float]], list[float]]] = [([], [])] * 3
    back = [([box(100.0, 200.0)], [0.4]), ([box(100.0, 200.0)], [0.9])]
    _, out = run(seen + gap + back)
    assert out[-2:] == [[1], [1]]
    _, out = run(seen + gap + back, ByteTrackConfig(rescue_lost=False))
    assert out[-2:] == [[-1], [1]]  # the 0.9 box re-finds it in stage 1 a frame later


def test_a_score_equal_to_track_thresh_is_low() -> None:
    # (low_thresh, track_thresh] is the low band: 0.6 exactly keeps the track alive
    frames = [([box(100.0, 200.0)], [0.9])] * 3 + [([box(100.0, 200.0)], [0.6])]
    _, out = run(frames)
    assert out[-1] == [1]
