"""Frames off the map: their buildings and paths are not matched but counted
(``skipped['off_map']``), persons are tracked as anywhere."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from pgg.demo import SAMPLE
from pgg.errors import InvalidInput
from pgg.grounding.window import GroundingConfig, RecordingState, ground_window
from pgg.osm.features import FeatureSet
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import Frame, Window
from pgg.sim import read_recording

NORTH_DEG = 0.3  # ~33 km north of Vaduz: off the bundled map


@pytest.fixture(scope="module")
def vaduz() -> OsmMap:
    return load_map(BUNDLED_MAP)


@pytest.fixture(scope="module")
def windows() -> list[Window]:
    return read_recording(SAMPLE).windows


def _moved(frame: Frame, dlat: float) -> Frame:
    return frame.model_copy(update={"pose": frame.pose.model_copy(
        update={"lat_deg": frame.pose.lat_deg + dlat})})


def _mapped(frames: list[Frame]) -> int:
    return sum(d.label in ("building", "path") and d.depth_m is not None
               for f in frames for d in f.detections)


def test_bounds_and_outside(vaduz: OsmMap) -> None:
    union = shapely.union_all(np.concatenate([vaduz.buildings.geoms, vaduz.paths.geoms]))
    np.testing.assert_allclose(vaduz.bounds_enu, union.bounds)  # shapely's own bounds
    e0, n0, e1, n1 = vaduz.bounds_enu
    pts = np.array([[e0 - 499.0, n0], [e0 - 501.0, n0], [e1, n1 + 501.0], [(e0 + e1) / 2, n0],
                    [e1 + 10.0, n1 + 10.0]])
    assert vaduz.outside(pts, 500.0).tolist() == [False, True, True, False, False]
    assert vaduz.outside(pts, 0.0).tolist() == [True, True, True, False, True]
    assert not vaduz.outside(pts, math.inf).any()
    empty = OsmMap.from_features(vaduz.frame, FeatureSet.empty("building"),
                                 FeatureSet.empty("path"))
    assert empty.outside(pts, 500.0).all()  # nothing mapped: everywhere is off the map


def test_a_window_off_the_map_matches_nothing_and_says_so(vaduz: OsmMap,
                                                          windows: list[Window]) -> None:
    window = next(w for w in windows if any(d.label == "person" for f in w.frames
                                            for d in f.detections))
    far = window.model_copy(update={"frames": [_moved(f, NORTH_DEG) for f in window.frames]})
    result, state = ground_window(vaduz, far, RecordingState())
    assert result.skipped["off_map"] == _mapped(far.frames) > 0
    assert {f.kind for f in result.facts} == {"person"}  # no unmatched building/path facts
    assert state.persons and not state.beliefs
    on_map, _ = ground_window(vaduz, window, RecordingState())
    assert "off_map" not in on_map.skipped
    assert {f.kind for f in on_map.facts} >= {"building", "path", "person"}
    persons = sorted(f.track_id for f in on_map.facts if f.kind == "person")
    assert sorted(f.track_id for f in result.facts) == persons


def test_only_the_frames_off_the_map_are_skipped(vaduz: OsmMap, windows: list[Window]) -> None:
    window = windows[0]
    half = len(window.frames) // 2
    frames = [f if i < half else _moved(f, NORTH_DEG) for i, f in enumerate(window.frames)]
    result, _ = ground_window(vaduz, window.model_copy(update={"frames": frames}),
                              RecordingState())
    assert result.skipped["off_map"] == _mapped(frames[half:])
    assert any(f.kind == "building" and f.osm_id for f in result.facts)
    everywhere = GroundingConfig(off_map_margin_m=math.inf)  # the check off
    unchecked, _ = ground_window(vaduz, window.model_copy(update={"frames": frames}),
                                 RecordingState(), everywhere)
    assert "off_map" not in unchecked.skipped


@pytest.mark.parametrize("margin", [-1.0, math.nan, "500"])
def test_bad_margin(margin: object) -> None:
    with pytest.raises(InvalidInput) as exc:
        GroundingConfig(off_map_margin_m=margin)  # type: ignore[arg-type]
    assert exc.value.field == "off_map_margin_m"
