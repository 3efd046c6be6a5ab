"""Glue with pgg.osm: a tiny hand-made map for visibility, path areas and the robot's path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import LineString, box

from pgg.geo.frames import EnuFrame
from pgg.grounding import (
    AssociationConfig,
    Observations,
    TrackBelief,
    associate,
    bearing_overlap,
    candidate_rows,
    half_widths_m,
    occluded,
    own_path_update,
    summarize,
)
from pgg.osm import FeatureSet, OsmMap, osm_key

KA, KB, KD, KE = (osm_key("way", i) for i in (1, 2, 3, 4))
ROAD, FOOT = osm_key("way", 10), osm_key("way", 11)


@pytest.fixture(scope="module")
def osm_map() -> OsmMap:
    # camera at the origin. A hides B (east); D (north) and E (north-east) side by side.
    buildings = FeatureSet.from_tags(
        "building", [KA, KB, KD, KE],
        [box(20, -5, 30, 5), box(40, -5, 50, 5), box(-5, 40, 5, 50), box(12, 40, 22, 50)],
        [{"building": "yes"}] * 4)
    paths = FeatureSet.from_tags(
        "path", [ROAD, FOOT], [LineString([(-50, 100), (50, 100)]),
                               LineString([(-50, 107), (50, 107)])],
        [{"highway": "residential"}, {"highway": "footway"}])
    return OsmMap.from_features(EnuFrame(47.14, 9.52), buildings, paths)


def run(osm_map: OsmMap, config: AssociationConfig, obs: Observations) -> dict[int | None, float]:
    b = associate(osm_map, "building", [TrackBelief.new(config)], obs, config)[0]
    out: dict[int | None, float] = dict(zip(b.keys.tolist(), b.probabilities().tolist(),
                                            strict=True))
    out[None] = b.null_probability
    return out


def test_occluded_building_is_penalised(osm_map: OsmMap) -> None:
    # point between A's back wall (x=30) and B's front wall (x=40): 5 m from both.
    obs = Observations.build([0, 0], [0.0, 1.0], [[35.0, 0.0]] * 2,
                             camera_enu=[[0.0, 0.0]] * 2)
    rows = candidate_rows(osm_map, "building", obs, AssociationConfig.default())
    by_key = dict(zip(rows.key.tolist(), (rows.occluded if rows.occluded is not None
                                          else []).tolist(), strict=True))
    assert by_key[KA] is False and by_key[KB] is True
    on = run(osm_map, AssociationConfig.default(), obs)
    off = run(osm_map, AssociationConfig.default().ablate("visibility"), obs)
    assert on[KA] > 0.9
    assert off[KA] == pytest.approx(off[KB])


def test_bearing_interval_must_overlap_the_footprint(osm_map: OsmMap) -> None:
    # point 3.5 m from D (x=5) and from E (x=12); the detection's bearing points at D.
    p = [8.5, 45.0]
    bearing_d = math.pi / 2
    obs = Observations.build([0], [0.0], [p], camera_enu=[[0.0, 0.0]],
                             az_min_rad=[bearing_d - 0.02], az_max_rad=[bearing_d + 0.02])
    on = run(osm_map, AssociationConfig.default(), obs)
    off = run(osm_map, AssociationConfig.default().ablate("visibility"), obs)
    assert on[KD] > 3 * on[KE]
    assert off[KD] == pytest.approx(off[KE])


def test_own_path_uses_path_areas(osm_map: OsmMap) -> None:
    # robot 4 m north of the road centre line (half width 3 m), 3 m south of the footway (1 m)
    t = np.arange(5.0)
    pos = np.column_stack([np.linspace(-10, 10, 5), np.full(5, 104.0)])
    cfg = AssociationConfig.default()
    on = summarize(own_path_update(osm_map, TrackBelief.new(cfg), t, pos, cfg))
    no_areas = cfg.ablate("path_areas")
    off = summarize(own_path_update(osm_map, TrackBelief.new(no_areas), t, pos, no_areas))
    assert on.best_key == ROAD and off.best_key == FOOT
    disabled = cfg.ablate("own_path")
    prior = TrackBelief.new(disabled)
    assert own_path_update(osm_map, prior, t, pos, disabled) is prior


def test_geometry_helpers() -> None:
    hw = half_widths_m(["footway", "residential", "unknown_type", "service", "path"],
                       np.array([np.nan, np.nan, np.nan, 5.0, np.nan]),
                       np.array([0, 2, 0, 0, 0]), np.array([False, False, False, False, True]))
    assert hw.tolist() == [1.0, 3.0, 1.5, 2.5, 0.0]
    two_pi = 2 * math.pi
    got = bearing_overlap(np.array([0.0, 6.0, 1.0, 0.0]), np.array([0.5, 0.3, 2.0, two_pi]),
                          np.array([0.4, 0.1, 2.5, 3.0]), np.array([1.0, 0.2, 3.0, 3.1]))
    assert got.tolist() == [True, True, False, True]
    occ = occluded(np.array([1, 1, 1, 1]), np.array([-1, 1, 2, 2]),
                   np.array([np.inf, 3.0, 3.0, 9.8]), np.array([10.0] * 4))
    assert occ.tolist() == [False, False, True, False]
