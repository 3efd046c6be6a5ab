"""Scenario scoring: the three comparisons on a hand-built map with hand-made truth."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import shapely

from pgg.errors import InvalidInput
from pgg.eval.scenario import (
    COMPARISONS,
    _online_speed_errors,
    cell_basis,
    has_reference,
    score_recording,
    summarize_scores,
)
from pgg.geo import EnuFrame
from pgg.grounding.config import AssociationConfig
from pgg.grounding.kalman import KalmanState
from pgg.grounding.persons import PersonTrack
from pgg.grounding.window import GroundingConfig, RecordingState
from pgg.osm.features import FeatureSet, osm_key
from pgg.osm.map import OsmMap
from pgg.schemas import Fact, Window, parse_window

LAT0, LON0, FX = 47.14, 9.52, 1000.0


def _map() -> OsmMap:
    frame = EnuFrame(LAT0, LON0, 0.0)
    buildings = FeatureSet.from_tags(
        "building", [osm_key("way", 1), osm_key("way", 2)],
        [shapely.box(20.0, -5.0, 30.0, 5.0), shapely.box(-5.0, 20.0, 5.0, 30.0)],
        [{"building": "yes", "name": "East"}, {"building": "yes", "name": "North"}])
    paths = FeatureSet.from_tags("path", [osm_key("way", 3)],
                                 [shapely.LineString([(-50.0, -1.0), (50.0, -1.0)])],
                                 [{"highway": "footway"}])
    return OsmMap.from_features(frame, buildings, paths)


def _window(seq: int, detections: list[dict[str, Any]]) -> Window:
    frames = [{"t_s": seq * 3.0 + i, "pose": {"lat_deg": LAT0, "lon_deg": LON0, "yaw_rad": 0.0,
                                               "sigma_pos_m": 0.5, "sigma_yaw_rad": 0.01},
               "detections": detections} for i in range(3)]
    return parse_window({
        "robot_id": "r", "recording_id": "rec", "window_id": f"rec/{seq}", "seq": seq,
        "t_start_s": seq * 3.0, "t_end_s": seq * 3.0 + 3.0,
        "camera": {"width_px": 1000, "height_px": 800, "fx_px": FX, "fy_px": FX, "cx_px": 500.0,
                   "cy_px": 400.0, "stereo_baseline_m": 0.5,
                   "body_from_camera": {"translation_m": [0.0, 0.0, 1.2]}},
        "frames": frames})


EAST = {"label": "building", "bbox_xyxy_px": [250.0, 300.0, 750.0, 500.0], "depth_m": 20.0,
        "track_id": "b1"}
# A false positive: a box straight ahead whose depth puts it in the open, 60 m east.
GHOST = {"label": "building", "bbox_xyxy_px": [480.0, 380.0, 520.0, 420.0], "depth_m": 60.0,
         "track_id": "fp1"}
CAR = {"label": "car", "bbox_xyxy_px": [100.0, 400.0, 200.0, 480.0], "depth_m": 10.0,
       "track_id": "c1"}


def _truth(seq: int, detections: dict[str, Any], visible: list[str], cars: int) -> dict[str, Any]:
    return {"window_id": f"rec/{seq}", "buildings_visible": visible,
            "paths_visible": ["way/3"], "path_under_robot": "way/3",
            "detections": detections, "persons": {}, "car_count": cars}


def test_three_comparisons_by_hand() -> None:
    windows = [_window(0, [EAST, CAR]), _window(1, [EAST, GHOST])]
    truth = [
        _truth(0, {"b1": {"label": "building", "osm_id": "way/1", "object": "way/1"},
                   "c1": {"label": "car", "osm_id": None, "object": "car-1"}},
               ["way/1", "way/2"], 2),
        _truth(1, {"b1": {"label": "building", "osm_id": "way/1", "object": "way/1"},
                   "fp1": {"label": "building", "osm_id": None, "object": None}},
               ["way/1"], 0),
    ]
    config = GroundingConfig(association=AssociationConfig.default())
    score = score_recording(_map(), windows, truth, config)
    b = score.sets["building"]
    assert b.predicted == [{"way/1"}, {"way/1"}]  # the ghost is "not in the map"
    assert b.detected_true == [{"way/1"}, {"way/1"}]
    assert b.detected == [{"way/1"}, {"way/1", "false-positive:fp1"}]
    assert b.visible == [{"way/1", "way/2"}, {"way/1"}]
    assert score.car_counts == [(1, 2), (0, 0)]
    table = summarize_scores([score], n_resamples=200)
    # osm_vs_gt: TP 2, FP 0, FN 1 -> F1 = 4 / 5; one of two windows exact.
    assert table["buildings"]["osm_vs_gt"]["f1"].value == pytest.approx(0.8)
    assert table["buildings"]["osm_vs_gt"]["subset_accuracy"].value == pytest.approx(0.5)
    assert table["buildings"]["osm_vs_detection"]["f1"].value == pytest.approx(1.0)
    # gt_vs_detection: TP 2, FP 1 (the ghost), FN 1 -> F1 = 4 / 6.
    assert table["buildings"]["gt_vs_detection"]["f1"].value == pytest.approx(4 / 6)
    assert table["car_count_mae"] == pytest.approx(0.5)
    assert table["paths"]["osm_vs_gt"]["f1"].value == pytest.approx(1.0)  # from the poses
    # what each cell rests on: 2 windows; way/1 and way/2 in view, way/1 detected
    assert table["basis"]["buildings"] == {
        "osm_vs_gt": {"n_windows": 2, "n_reference_windows": 2, "n_reference_objects": 2,
                      "n_predicted_objects": 1},
        "osm_vs_detection": {"n_windows": 2, "n_reference_windows": 2,
                             "n_reference_objects": 1, "n_predicted_objects": 1},
        "gt_vs_detection": {"n_windows": 2, "n_reference_windows": 2,
                            "n_reference_objects": 2, "n_predicted_objects": 2}}


def test_a_recording_with_no_building_in_view_has_no_building_reference() -> None:
    """Two empty sets score F1 1 by convention: the basis says there was nothing to find
    (and the ghost is the detector's one predicted object)."""
    windows = [_window(0, [GHOST])]
    truth = [_truth(0, {"fp1": {"label": "building", "osm_id": None, "object": None}}, [], 0)]
    score = score_recording(_map(), windows, truth, GroundingConfig())
    table = summarize_scores([score], n_resamples=50)
    assert table["buildings"]["osm_vs_gt"]["f1"].value == 1.0  # by convention
    basis = table["basis"]["buildings"]
    assert not any(has_reference(basis[cmp]) for cmp in COMPARISONS)
    assert basis["gt_vs_detection"]["n_predicted_objects"] == 1
    assert has_reference(table["basis"]["paths"]["osm_vs_gt"])  # way/3 is in view


def test_cell_basis_by_hand() -> None:
    assert cell_basis([set(), {"a"}, {"a", "x"}], [{"a"}, set(), {"a", "b"}]) == {
        "n_windows": 3, "n_reference_windows": 2, "n_reference_objects": 2,
        "n_predicted_objects": 2}
    assert cell_basis([], []) == {"n_windows": 0, "n_reference_windows": 0,
                                  "n_reference_objects": 0, "n_predicted_objects": 0}


def test_truth_must_line_up() -> None:
    windows = [_window(0, [EAST])]
    with pytest.raises(InvalidInput) as info:
        score_recording(_map(), windows, [], GroundingConfig())
    assert info.value.field == "truth"
    bad = [_truth(5, {}, [], 0)]
    with pytest.raises(InvalidInput) as info:
        score_recording(_map(), windows, bad, GroundingConfig())
    assert info.value.field == "truth[0].window_id"


def test_bundled_sample_recording_scores() -> None:
    """The bundled sample replays through the scorer; pgg's default beats the paper's model."""
    from pgg.demo import SAMPLE
    from pgg.osm.load import BUNDLED_MAP, load_map
    from pgg.sim import read_recording

    rec = read_recording(SAMPLE)
    assert len(rec.windows) == 40 and all(len(w.frames) == 60 for w in rec.windows)
    osm_map = load_map(BUNDLED_MAP)
    tables = {name: summarize_scores([score_recording(
        osm_map, rec.windows, rec.truth, GroundingConfig(association=cfg))], n_resamples=100)
        for name, cfg in (("paper", AssociationConfig.paper()),
                          ("default", AssociationConfig.default()))}
    paper, default = (tables[n]["buildings"]["osm_vs_detection"]["f1"].value
                      for n in ("paper", "default"))
    assert default >= 0.95
    assert default > paper
    assert tables["default"]["speed_rmse_kmh"] <= 1.5


def _track(t0: float, t1: float, name: str) -> PersonTrack:
    state = KalmanState(np.zeros(4), np.eye(4), t1, 3)
    return PersonTrack(state, [t0, (t0 + t1) / 2, t1], [(0.0, 0.0)] * 3,
                       [np.eye(2)] * 3, name)


def test_online_speed_errors_by_hand() -> None:
    """Each person fact against its person's true speed at the latest track's last
    observation; its age from that track's first observation."""
    state = RecordingState(persons={"person:a": _track(0.0, 2.0, "Person_01"),
                                    "person:b": _track(3.0, 7.5, "Person_01"),
                                    "person:c": _track(1.0, 2.0, "Person_02")})
    truth = {"a": ([0.0, 10.0], [2.0, 2.0]), "b": ([0.0, 10.0], [3.0, 5.0])}
    facts = [Fact(kind="person", track_id="Person_01", speed_kmh=4.5),
             Fact(kind="person", track_id="Person_02", speed_kmh=1.0),  # no truth
             Fact(kind="building", track_id="b7", osm_id="way/1")]
    out = _online_speed_errors(facts, state, truth)
    # track b is Person_01's latest: truth at 7.5 s is 3 + 2 * 0.75 = 4.5
    assert out == [(pytest.approx(4.5), pytest.approx(0.0))]
    facts[0] = Fact(kind="person", track_id="Person_01", speed_kmh=6.0)
    assert _online_speed_errors(facts, state, truth) == [(pytest.approx(4.5),
                                                          pytest.approx(1.5))]
