"""``passage`` (a camera's own footprint does not hide) and ``bearing_margin`` (pose error)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box

from pgg.geo.frames import EnuFrame
from pgg.grounding import AssociationConfig, Observations, candidate_rows
from pgg.grounding.osm_link import VISIBILITY_MARGIN_RAD, pose_margin_rad, skip_home_walls
from pgg.osm import FeatureSet, OsmMap, osm_key

KA, KB, KD, KE = (osm_key("way", i) for i in (1, 2, 3, 4))


@pytest.fixture(scope="module")
def osm_map() -> OsmMap:
    # A [20, 30] x [-5, 5] then B [40, 50] x [-5, 5] east of the origin;
    # D [-5, 5] x [40, 50] and E [12, 22] x [40, 50] north of it.
    buildings = FeatureSet.from_tags(
        "building", [KA, KB, KD, KE],
        [box(20, -5, 30, 5), box(40, -5, 50, 5), box(-5, 40, 5, 50), box(12, 40, 22, 50)],
        [{"building": "yes"}] * 4)
    return OsmMap.from_features(EnuFrame(47.14, 9.52), buildings,
                                FeatureSet.from_tags("path", [], [], []))


@pytest.mark.parametrize(("far", "home", "expected"), [
    (30.0, 0, 1),   # leaves A at x = 30, meets B's wall at x = 40 (range 15 < 30)
    (8.0, 0, -1),   # past A's wall the ray ends at x = 33, short of B
    (30.0, -1, 0),  # no home footprint: A's wall stays the first hit
])
def test_skip_home_walls_casts_on_past_the_home_wall(osm_map: OsmMap, far: float, home: int,
                                                     expected: int) -> None:
    # camera inside A at (25, 0) looking east: its first hit is A's own wall, 5 m away.
    hit = skip_home_walls(osm_map, np.array([[25.0, 0.0]]), np.array([0.0]), np.array([far]),
                          np.array([0]), np.array([5.0]), np.array([home]))
    assert hit.tolist() == [expected]


def test_passage_lets_a_camera_inside_a_footprint_see_past_it(osm_map: OsmMap) -> None:
    # camera at (25, 0) inside A, point at (45, 0) inside B: A's walls are around the camera.
    obs = Observations.build([0], [0.0], [[45.0, 0.0]], camera_enu=[[25.0, 0.0]])
    on = candidate_rows(osm_map, "building", obs, AssociationConfig.default())
    off = candidate_rows(osm_map, "building", obs, AssociationConfig.default().ablate("passage"))
    assert on.occluded is not None and off.occluded is not None
    assert dict(zip(on.key.tolist(), on.occluded.tolist(), strict=True))[KB] is False
    assert dict(zip(off.key.tolist(), off.occluded.tolist(), strict=True))[KB] is True


@pytest.mark.parametrize(("ray", "cov", "expected"), [
    # cross-ray (north) sigma 2 m at 10 m: atan2(2 * 2, 10) = 0.380506 rad
    ([10.0, 0.0], [[4.0, 0.0], [0.0, 4.0]], math.atan2(4.0, 10.0)),
    # the spread lies along the ray: only the heading margin (2 degrees) is left
    ([10.0, 0.0], [[100.0, 0.0], [0.0, 1e-4]], math.radians(2.0)),
    # ray north-east, cov stretched along (-1, 1)/sqrt 2 with variance 9: atan2(6, 10)
    ([10.0 / math.sqrt(2), 10.0 / math.sqrt(2)], [[5.0, -4.0], [-4.0, 5.0]],
     math.atan2(6.0, 10.0)),
])
def test_pose_margin_is_two_cross_ray_sigmas_at_the_range(ray: list[float],
                                                         cov: list[list[float]],
                                                         expected: float) -> None:
    got = pose_margin_rad(np.array([ray]), np.array([cov]))
    assert got[0] == pytest.approx(expected, rel=1e-9)
    assert got[0] >= VISIBILITY_MARGIN_RAD


def test_bearing_margin_widens_the_interval_by_the_pose_error(osm_map: OsmMap) -> None:
    # Detection at bearing pi/2 +- 0.02 from the origin, point (8.5, 45) (range 45.80 m).
    # E spans atan2(40, 22) = 1.0688 .. atan2(50, 12) = 1.3354 rad: a miss as observed.
    # Position sigma 10 m: margin atan2(20, 45.80) = 0.4117, interval from 1.1391 rad,
    # which overlaps E.
    obs = Observations.build([0], [0.0], [[8.5, 45.0]], cov_enu=[[[100.0, 0.0], [0.0, 100.0]]],
                             camera_enu=[[0.0, 0.0]], az_min_rad=[math.pi / 2 - 0.02],
                             az_max_rad=[math.pi / 2 + 0.02])
    on = candidate_rows(osm_map, "building", obs, AssociationConfig.default())
    off = candidate_rows(osm_map, "building", obs,
                         AssociationConfig.default().ablate("bearing_margin"))
    assert on.bearing_miss is not None and off.bearing_miss is not None
    assert dict(zip(off.key.tolist(), off.bearing_miss.tolist(), strict=True))[KE] is True
    assert dict(zip(on.key.tolist(), on.bearing_miss.tolist(), strict=True))[KE] is False
    assert dict(zip(on.key.tolist(), on.bearing_miss.tolist(), strict=True))[KD] is False
