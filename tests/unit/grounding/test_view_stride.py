"""visibility_stride_s: one view per track and interval for the extents and the rays."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import LineString, box

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame
from pgg.grounding import AssociationConfig, Observations, candidate_rows
from pgg.grounding.observations import CandidateRows
from pgg.grounding.osm_link import view_rows
from pgg.osm import FeatureSet, OsmMap, osm_key

KA, KB = osm_key("way", 1), osm_key("way", 2)
ROAD, FOOT = osm_key("way", 10), osm_key("way", 11)


@pytest.fixture(scope="module")
def osm_map() -> OsmMap:
    # A (x 20..30) and B (x 40..50) side by side on the x axis; two ways to the north.
    buildings = FeatureSet.from_tags("building", [KA, KB],
                                     [box(20, -5, 30, 5), box(40, -5, 50, 5)],
                                     [{"building": "yes"}] * 2)
    paths = FeatureSet.from_tags(
        "path", [ROAD, FOOT], [LineString([(-50, 60), (50, 60)]),
                               LineString([(0, 40), (0, 90)])],
        [{"highway": "residential"}, {"highway": "footway"}])
    return OsmMap.from_features(EnuFrame(47.14, 9.52), buildings, paths)


@pytest.mark.parametrize(("track", "t", "stride", "expected"), [
    # hand-worked: track 0 starts at 0.0 (intervals [0, .25), [.25, .5)); track 1 at
    # 0.05 (0.6 lies in its third interval); the earliest of an interval is its view
    ([0, 0, 0, 0, 1, 1], [0.0, 0.1, 0.3, 0.26, 0.05, 0.6], 0.25, [0, 0, 3, 3, 4, 5]),
    ([0, 0, 0, 0, 1, 1], [0.0, 0.1, 0.3, 0.26, 0.05, 0.6], 0.0, [0, 1, 2, 3, 4, 5]),
    # equal times: the lower index; a frame at exactly one stride opens the next interval
    ([2, 2, 2], [1.0, 1.0, 1.25], 0.25, [0, 0, 2]),
    ([0, 1, 0, 1], [0.0, 0.0, 0.05, 0.05], 1.0, [0, 1, 0, 1]),
])
def test_view_rows(track: list[int], t: list[float], stride: float,
                   expected: list[int]) -> None:
    out = view_rows(np.array(track, np.int64), np.array(t), stride)
    assert out.tolist() == expected
    assert np.array_equal(out[out], out)


def test_stride_must_be_finite_and_non_negative() -> None:
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(InvalidInput, match="visibility_stride_s"):
            AssociationConfig.default(visibility_stride_s=bad)


def _rows_by_pair(rows: CandidateRows) -> dict[tuple[int, ...], tuple[float, ...]]:
    """(obs, key, leaked, depth sample) -> (distance, occluded, bearing miss, coverage)."""
    def col(values: np.ndarray | None, fill: float) -> list[float]:
        return [fill] * len(rows) if values is None else values.astype(float).tolist()

    keys = zip(rows.obs_index.tolist(), rows.key.tolist(), col(rows.leaked, 0),
               col(rows.depth_sample, 0), strict=True)
    values = zip(rows.distance_m.tolist(), col(rows.occluded, -1), col(rows.bearing_miss, -1),
                 col(rows.wedge_coverage, -1), strict=True)
    return {tuple(int(k) for k in key): value for key, value in zip(keys, values, strict=True)}


@pytest.mark.parametrize("kind", ["building", "path"])
def test_stride_zero_is_every_observation_on_its_own(osm_map: OsmMap, kind: str) -> None:
    # one track at 20 Hz, its camera jumping between two places 40 m apart (which a
    # shared view would get wrong); stride 0 must equal grounding each observation
    # alone (each its own view, as before the setting existed)
    n = 6
    t = 0.05 * np.arange(n)
    cam = np.where((np.arange(n) % 2 == 1)[:, None], [35.0, 30.0], [0.0, 0.0]) + 0.1 * t[:, None]
    target = np.array([35.0, 0.0]) if kind == "building" else np.array([5.0, 58.0])
    point = target + 0.3 * np.column_stack([np.sin(np.arange(n)), np.cos(np.arange(n))])
    bearing = np.arctan2(point[:, 1] - cam[:, 1], point[:, 0] - cam[:, 0])
    obs = Observations.build(np.zeros(n, np.int64), t, point,
                             np.tile(np.eye(2), (n, 1, 1)), cam, bearing - 0.1, bearing + 0.1)
    config = AssociationConfig.default(visibility_stride_s=0.0)
    together = _rows_by_pair(candidate_rows(osm_map, kind, obs, config))  # type: ignore[arg-type]
    alone: dict[tuple[int, ...], tuple[float, ...]] = {}
    for i in range(n):
        one = Observations.build([0], t[i:i + 1], point[i:i + 1], np.eye(2)[None],
                                 cam[i:i + 1], bearing[i:i + 1] - 0.1, bearing[i:i + 1] + 0.1)
        for (_, *rest), value in _rows_by_pair(
                candidate_rows(osm_map, kind, one, config)).items():  # type: ignore[arg-type]
            alone[(i, *rest)] = value
    assert together.keys() == alone.keys() and together
    for key, value in together.items():
        assert value == pytest.approx(alone[key], abs=1e-12)


def test_shared_flags_come_from_the_view_of_the_same_track_and_interval(
        osm_map: OsmMap) -> None:
    # Observation 0 (track 0, t 0) sees A from the west, in front of B. Observation 1
    # (track 0, t 0.1) looks down x = 35 from the north, between A and B: its own ray
    # meets neither. Observation 2 is track 1 at that same place and time, and
    # observation 3 track 0 again, in its next interval (t 0.3).
    cam = [[0.0, 0.0], [35.0, 30.0], [35.0, 30.0], [35.0, 30.0]]
    obs = Observations.build([0, 0, 1, 0], [0.0, 0.1, 0.1, 0.3], [[35.0, 0.0]] * 4,
                             camera_enu=cam)

    def occluded(stride: float) -> dict[tuple[int, int], bool]:
        rows = candidate_rows(osm_map, "building", obs,
                              AssociationConfig.default(visibility_stride_s=stride))
        assert rows.occluded is not None
        return dict(zip(zip(rows.obs_index.tolist(), rows.key.tolist(), strict=True),
                        rows.occluded.tolist(), strict=True))

    own, shared = occluded(0.0), occluded(0.25)
    assert own[(0, KA)] is False and own[(0, KB)] is True
    assert own[(1, KA)] is True and own[(1, KB)] is True  # its own ray meets neither
    for key in (KA, KB):
        assert shared[(0, key)] == own[(0, key)]
        assert shared[(1, key)] == own[(0, key)]  # observation 0's view
        assert shared[(2, key)] == own[(2, key)]  # another track: its own view
        assert shared[(3, key)] == own[(3, key)]  # the next interval: its own view
