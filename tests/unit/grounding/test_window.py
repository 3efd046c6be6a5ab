"""Window grounding end to end on hand-built maps and on the bundled Vaduz walk."""

from __future__ import annotations

import math
from typing import Any

import pytest
import shapely

from pgg.errors import InvalidInput
from pgg.geo import EnuFrame
from pgg.grounding.config import AssociationConfig
from pgg.grounding.window import GroundingConfig, RecordingState, finalize, ground_window
from pgg.osm.features import FeatureSet, key_to_id, osm_key
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import parse_window
from pgg.sim.walk import WalkConfig, walk_windows

LAT0, LON0 = 47.14, 9.52
FX = 1000.0


def _map() -> OsmMap:
    """Two 10 m square buildings: 'East' centred 25 m east, 'North' 25 m north of the origin."""
    frame = EnuFrame(LAT0, LON0, 0.0)
    east = shapely.box(20.0, -5.0, 30.0, 5.0)
    north = shapely.box(-5.0, 20.0, 5.0, 30.0)
    buildings = FeatureSet.from_tags(
        "building", [osm_key("way", 1), osm_key("way", 2)], [east, north],
        [{"building": "yes", "name": "East"}, {"building": "yes", "name": "North"}])
    path = shapely.LineString([(-50.0, -1.0), (50.0, -1.0)])
    paths = FeatureSet.from_tags("path", [osm_key("way", 3)], [path],
                                 [{"highway": "footway", "surface": "gravel"}])
    return OsmMap.from_features(frame, buildings, paths)


def _window(yaw_rad: float, detections: list[dict[str, Any]], n_frames: int = 3,
            seq: int = 0) -> dict[str, Any]:
    frames = [{"t_s": seq * 3.0 + i * 0.5,
               "pose": {"lat_deg": LAT0, "lon_deg": LON0, "alt_m": 0.0, "yaw_rad": yaw_rad,
                        "sigma_pos_m": 0.5, "sigma_yaw_rad": 0.01},
               "detections": detections} for i in range(n_frames)]
    return {"robot_id": "r", "recording_id": "rec", "window_id": f"rec/{seq}", "seq": seq,
            "t_start_s": seq * 3.0, "t_end_s": seq * 3.0 + 3.0,
            "camera": {"width_px": 1000, "height_px": 800, "fx_px": FX, "fy_px": FX,
                       "cx_px": 500.0, "cy_px": 400.0, "stereo_baseline_m": 0.5,
                       "body_from_camera": {"translation_m": [0.0, 0.0, 1.2]}},
            "frames": frames}


def _facade_box(depth_m: float) -> list[float]:
    # The facade at 20 m straight ahead spans +-5 m: u = 500 -+ FX * 5 / 20.
    half = FX * 5.0 / depth_m
    return [500.0 - half, 300.0, 500.0 + half, 500.0]


@pytest.mark.parametrize(("yaw", "expected"), [(0.0, "East"), (math.pi / 2, "North")])
@pytest.mark.parametrize("model", ["paper", "default"])
def test_building_straight_ahead_is_matched(yaw: float, expected: str, model: str) -> None:
    """Hand-worked: facing East (yaw 0) the box centre at 20 m depth lies on East's facade."""
    osm_map = _map()
    det = {"label": "building", "bbox_xyxy_px": _facade_box(20.0), "depth_m": 20.0,
           "track_id": "b1"}
    config = GroundingConfig(association=AssociationConfig.paper() if model == "paper"
                             else AssociationConfig.default())
    result, state = ground_window(osm_map, parse_window(_window(yaw, [det])), RecordingState(),
                                  config)
    (fact,) = [f for f in result.facts if f.kind == "building"]
    assert fact.name == expected
    assert fact.osm_id == ("way/1" if expected == "East" else "way/2")
    assert fact.n_observations == 3
    assert fact.probability is not None and fact.probability > 0.9
    assert state.windows_applied == 1


def test_robot_path_from_poses_alone() -> None:
    osm_map = _map()
    result, _ = ground_window(osm_map, parse_window(_window(0.0, [])), RecordingState())
    (fact,) = [f for f in result.facts if f.kind == "path"]
    assert (fact.track_id, fact.osm_id, fact.usage, fact.surface) == (
        "robot", "way/3", "footway", "gravel")


def test_missing_depth_is_skipped_and_counted() -> None:
    det = {"label": "building", "bbox_xyxy_px": _facade_box(20.0), "track_id": "b1"}
    result, state = ground_window(_map(), parse_window(_window(0.0, [det])), RecordingState())
    assert result.skipped == {"no_depth": 3}
    assert not [f for f in result.facts if f.kind == "building"]
    assert "building:b1" not in state.beliefs


def test_bbox_outside_image_names_the_field_and_keeps_state() -> None:
    osm_map = _map()
    good = {"label": "building", "bbox_xyxy_px": _facade_box(20.0), "depth_m": 20.0,
            "track_id": "b1"}
    _, state = ground_window(osm_map, parse_window(_window(0.0, [good])), RecordingState())
    before = state.beliefs["building:b1"].to_bytes()
    bad = {"label": "car", "bbox_xyxy_px": [2000.0, 10.0, 2100.0, 50.0], "depth_m": 5.0}
    window = _window(0.0, [good, bad], seq=1)
    with pytest.raises(InvalidInput) as info:
        ground_window(osm_map, parse_window(window), state)
    assert info.value.field == "frames[0].detections[1].bbox_xyxy_px"
    assert state.beliefs["building:b1"].to_bytes() == before  # nothing half-applied


@pytest.mark.parametrize(("bad", "field"), [
    # k1 = -0.8 inverts only within 0.430 * FX = 430 px of the centre (u = 500)
    ({"bbox_xyxy_px": [10.0, 380.0, 60.0, 420.0]}, "bbox_xyxy_px"),
    ({"bbox_xyxy_px": [400.0, 380.0, 600.0, 420.0], "point_px": [20.0, 400.0]}, "point_px"),
    ({"bbox_xyxy_px": [460.0, 300.0, 540.0, 790.0]}, None),  # the foot of a facade inverts
])
def test_uninvertible_pixel_names_the_detection(bad: dict[str, Any], field: str | None) -> None:
    good = {"label": "building", "bbox_xyxy_px": _facade_box(20.0), "depth_m": 20.0,
            "track_id": "b1"}
    window = _window(0.0, [good, {"label": "car", "depth_m": 5.0, **bad}])
    window["camera"]["distortion"] = [-0.8, 0.0, 0.0, 0.0, 0.0]
    if field is None:
        ground_window(_map(), parse_window(window), RecordingState())
        return
    with pytest.raises(InvalidInput) as info:
        ground_window(_map(), parse_window(window), RecordingState())
    assert info.value.field == f"frames[0].detections[1].{field}"
    assert "camera.distortion can be inverted" in info.value.reason


def test_counts_are_unique_tracks() -> None:
    cars = [{"label": "car", "bbox_xyxy_px": [100, 400, 200, 480], "depth_m": 10.0,
             "track_id": f"c{i}"} for i in range(4)]
    result, _ = ground_window(_map(), parse_window(_window(0.0, cars, n_frames=5)),
                              RecordingState())
    assert result.counts == {"car": 4}


def test_bundled_walk_is_grounded() -> None:
    """The demo walk: every building in view matched, the person's speed recovered."""
    osm_map = load_map(BUNDLED_MAP)
    windows, truth = walk_windows(osm_map, WalkConfig(seed=3, n_windows=6))
    state = RecordingState()
    hits = total = 0
    for window, in_view in zip(windows, truth.building_keys, strict=True):
        result, state = ground_window(osm_map, window, state)
        matched = {f.osm_id for f in result.facts if f.kind == "building"}
        hits += len(matched & {key_to_id(k) for k in in_view})
        total += len(in_view)
    assert total > 10
    assert hits / total >= 0.9
    (person,) = finalize(state)
    assert person.speed_kmh is not None
    assert abs(person.speed_kmh - truth.person_speed_kmh) < 1.0


def test_partial_state_equals_full_state() -> None:
    """A store that loads only touched_tracks() per window gives the same facts."""
    from dataclasses import replace

    from pgg.grounding.window import touched_tracks

    osm_map = load_map(BUNDLED_MAP)
    windows, _ = walk_windows(osm_map, WalkConfig(seed=5, n_windows=5))
    full = RecordingState()
    stored = RecordingState()
    for window in windows:
        expected, full = ground_window(osm_map, window, full)
        names = touched_tracks(window)
        partial = replace(stored,
                          beliefs={k: v for k, v in stored.beliefs.items() if k in names},
                          persons={k: v for k, v in stored.persons.items() if k in names})
        got, partial = ground_window(osm_map, window, partial)
        assert got.facts == expected.facts
        stored = replace(partial, beliefs={**stored.beliefs, **partial.beliefs},
                         persons={**stored.persons, **partial.persons})
    assert stored.n_persons == full.n_persons == 1


def test_person_depth_outlier_is_gated() -> None:
    """A person box whose depth bled onto something nearer is not folded into the
    online state; the history keeps it and the robust smoother leaves it out."""
    import numpy as np

    from pgg.grounding.kalman import KalmanConfig
    from pgg.grounding.robust import smooth_track

    box = [480.0, 300.0, 520.0, 500.0]  # straight ahead; the depth says where
    frames = []
    for i in range(12):
        depth = 4.0 if i == 8 else 10.0 + 0.07 * i  # walking away at ~1.4 m/s; one bled sample
        frames.append({"label": "person", "bbox_xyxy_px": box, "depth_m": depth,
                       "track_id": "p1"})
    window = _window(0.0, [], n_frames=12)
    for frame, det in zip(window["frames"], frames, strict=True):
        frame["t_s"] = frame["t_s"] * 0.1  # 20 Hz-like spacing: 0.05 s apart
        frame["detections"] = [det]
    gated, state = ground_window(_map(), parse_window(window), RecordingState())
    assert gated.skipped["person_outliers"] == 1
    track = state.persons["person:p1"]
    assert track.state.n == 11 and len(track.t_s) == 12
    smooth = smooth_track(track.t_s, track.z_enu, np.asarray(track.r_enu))
    assert np.flatnonzero(~smooth.inliers).tolist() == [8]
    open_cfg = GroundingConfig(kalman=KalmanConfig(gate_chi2=None))
    ungated, state2 = ground_window(_map(), parse_window(window), RecordingState(), open_cfg)
    assert ungated.skipped["person_outliers"] == 0
    assert len(state2.persons["person:p1"].t_s) == 12


def test_innovation_chi2_by_hand() -> None:
    """At dt -> 0 the prediction is the state: y^T (P_pos + R)^-1 y."""
    import numpy as np

    from pgg.grounding.kalman import KalmanConfig, innovation_chi2

    x = np.array([0.0, 0.0, 0.0, 0.0])
    P = np.diag([1.0, 0.0, 4.0, 0.0])
    R = np.diag([3.0, 4.0])
    z = np.array([2.0, 4.0])
    # S = diag(4, 8): 2^2 / 4 + 4^2 / 8 = 1 + 2 = 3
    assert innovation_chi2(x, P, 1e-9, z, R, KalmanConfig()) == pytest.approx(3.0, rel=1e-6)


def test_facts_carry_distance_and_bearing_from_the_robot() -> None:
    """Robot at the origin heading North: the 'North' facade 20 m ahead is at bearing 0;
    a person 10 m ahead and 2.5 m to the left (u = 500 - FX * 2.5 / 10) at +14.0 deg."""
    dets = [{"label": "building", "bbox_xyxy_px": _facade_box(20.0), "depth_m": 20.0,
             "track_id": "b1"},
            {"label": "person", "bbox_xyxy_px": [225.0, 300.0, 275.0, 500.0], "depth_m": 10.0,
             "track_id": "p1"}]
    result, _ = ground_window(_map(), parse_window(_window(math.pi / 2, dets)),
                              RecordingState())
    by_kind = {f.kind: f for f in result.facts}
    assert by_kind["building"].name == "North"
    assert by_kind["building"].distance_m == pytest.approx(20.0, abs=0.05)
    assert by_kind["building"].bearing_deg == pytest.approx(0.0, abs=0.05)
    person = by_kind["person"]
    assert person.distance_m == pytest.approx(math.hypot(10.0, 2.5), abs=0.15)
    assert person.bearing_deg == pytest.approx(math.degrees(math.atan2(2.5, 10.0)), abs=0.5)
    robot_path = next(f for f in result.facts if f.track_id == "robot")
    assert robot_path.distance_m is None and robot_path.bearing_deg is None


def test_point_px_is_the_pixel_projected() -> None:
    """A person box centred on the optical axis, but its depth belongs to a pixel
    2.5 m left at 10 m (u = 500 - FX * 2.5 / 10): the fact's bearing follows point_px."""
    det = {"label": "person", "bbox_xyxy_px": [480.0, 300.0, 520.0, 500.0], "depth_m": 10.0,
           "track_id": "p1"}
    plain, _ = ground_window(_map(), parse_window(_window(math.pi / 2, [det])), RecordingState())
    moved, _ = ground_window(_map(), parse_window(_window(
        math.pi / 2, [{**det, "point_px": [250.0, 400.0]}])), RecordingState())
    (a,) = [f for f in plain.facts if f.kind == "person"]
    (b,) = [f for f in moved.facts if f.kind == "person"]
    assert a.bearing_deg == pytest.approx(0.0, abs=0.5)
    assert b.bearing_deg == pytest.approx(math.degrees(math.atan2(2.5, 10.0)), abs=0.5)
