"""``surface_extent`` worked by hand: a path detection's density is about one over
the visible ground of its surface, so a plaza the camera stands on explains a far
point worse than a street does."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import LineString, box

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame
from pgg.grounding import (
    AssociationConfig,
    CandidateRows,
    Observations,
    candidate_rows,
    log_likelihoods,
)
from pgg.grounding.osm_link import extent_ratios, path_sizes
from pgg.osm import FeatureSet, OsmMap, osm_key

PLAZA, STREET, AVENUE = (osm_key("way", i) for i in (20, 21, 22))
NAN = math.nan
#: Gaussian, fixed sigma 10 m, only the candidates' surfaces: the new factor alone.
ONLY_EXTENT = AssociationConfig.default(
    mahalanobis=False, heavy_tail=False, null_hypothesis=False, visibility=False,
    path_areas=False, own_path=False, depth_bleed=False, window_tempering=False,
    path_wedge=False, mask_leak=False, ground_height=False, exclusive_masks=False,
    radius_m=30.0)


@pytest.mark.parametrize(("area", "length", "width", "reach", "want"), [
    # a 2494 m^2 plaza seen to 24 m: its disc pi 24^2 = 1809.6 m^2 over 8 m x 48 m
    (2494.0, NAN, NAN, 24.0, math.pi * 24 / 16),
    # the same plaza seen to 5 m: pi 25 = 78.5 m^2 < 8 m x 10 m, not penalised
    (2494.0, NAN, NAN, 5.0, 1.0),
    # seen to 40 m the plaza shows all of itself: 2494 / 640
    (2494.0, NAN, NAN, 40.0, 2494.0 / 640.0),
    # a small square (500 m^2) at 40 m: 500 / 640 < 1
    (500.0, NAN, NAN, 40.0, 1.0),
    # a 12 m avenue crossing the 48 m disc: 12 x 48 / 384
    (NAN, 100.0, 12.0, 24.0, 1.5),
    # a 20 m long piece of it shows 12 x 20 = 240 m^2 < 384 m^2
    (NAN, 20.0, 12.0, 24.0, 1.0),
    # a 6 m street is never penalised: 6 x 48 < 8 x 48
    (NAN, 100.0, 6.0, 24.0, 1.0),
])
def test_extent_ratios_by_hand(area: float, length: float, width: float, reach: float,
                               want: float) -> None:
    got = extent_ratios(np.array([area]), np.array([length]), np.array([width]),
                        np.array([reach]), 8.0)
    assert got == pytest.approx([want], rel=1e-12)


@pytest.fixture(scope="module")
def plaza() -> OsmMap:
    # a 50 m x 50 m pedestrian area around the origin, a 6 m street along y = 30 and
    # a 12 m wide avenue along y = -40
    paths = FeatureSet.from_tags(
        "path", [PLAZA, STREET, AVENUE],
        [box(-25.0, -25.0, 25.0, 25.0), LineString([(-50, 30), (50, 30)]),
         LineString([(-50, -40), (50, -40)])],
        [{"highway": "pedestrian", "area": "yes"}, {"highway": "residential"},
         {"highway": "primary", "width": "12"}])
    buildings = FeatureSet.from_tags("building", [], [], [])
    return OsmMap.from_features(EnuFrame(47.14, 9.52), buildings, paths)


def test_path_sizes(plaza: OsmMap) -> None:
    area, length, width = path_sizes(plaza.paths)
    assert area[0] == pytest.approx(2500.0) and np.isnan(area[1:]).all()
    assert length[1:] == pytest.approx([100.0, 100.0]) and np.isnan(length[0])
    assert width[1:] == pytest.approx([6.0, 12.0]) and np.isnan(width[0])
    assert path_sizes(plaza.paths)[0] is area  # cached


def _rows(osm_map: OsmMap, point: list[float], cfg: AssociationConfig) -> CandidateRows:
    obs = Observations.build([0], [0.0], [point], None, [[0.0, 0.0]], [1.4], [1.7])
    return candidate_rows(osm_map, "path", obs, cfg)


def test_far_point_on_the_plaza_prefers_the_street(plaza: OsmMap) -> None:
    # The camera stands on the plaza; the point lies 24 m north, 1 m inside it and
    # 6 m from the street's centre line.
    rows = _rows(plaza, [0.0, 24.0], ONLY_EXTENT)
    assert rows.log_extent is not None
    by_key = dict(zip(rows.key.tolist(), rows.log_extent.tolist(), strict=True))
    assert by_key == pytest.approx({PLAZA: math.log(math.pi * 24 / 16), STREET: 0.0})
    obs = Observations.build([0], [0.0], [[0.0, 24.0]], None, [[0.0, 0.0]])
    ll, _, _ = log_likelihoods(obs, rows, ONLY_EXTENT)
    got = dict(zip(rows.key.tolist(), ll.tolist(), strict=True))
    # plaza: distance 0, x 1 / 4.71; street: exp(-36 / 200) = x 1 / 1.20
    assert got == pytest.approx({PLAZA: -math.log(math.pi * 24 / 16), STREET: -0.18})
    assert got[STREET] > got[PLAZA]
    off = _rows(plaza, [0.0, 24.0], ONLY_EXTENT.ablate("surface_extent"))
    assert off.log_extent is None
    assert log_likelihoods(obs, off, ONLY_EXTENT)[0].max() == pytest.approx(0.0)


def test_near_point_on_the_plaza_is_not_penalised(plaza: OsmMap) -> None:
    rows = _rows(plaza, [0.0, 5.0], ONLY_EXTENT)
    assert rows.key.tolist() == [PLAZA, STREET]  # the street 25 m away, in the 30 m radius
    assert rows.log_extent == pytest.approx([0.0, 0.0])  # pi 25 m^2 < 8 m x 10 m


def test_wide_line_way(plaza: OsmMap) -> None:
    # 24 m south of the camera, 16 m from the avenue's centre line (and 1 m inside
    # the plaza): the avenue shows 12 m x 48 m of itself, 1.5 references
    rows = _rows(plaza, [0.0, -24.0], ONLY_EXTENT)
    assert rows.log_extent is not None
    by_key = dict(zip(rows.key.tolist(), rows.log_extent.tolist(), strict=True))
    assert by_key[AVENUE] == pytest.approx(math.log(1.5))


def test_rows_and_config_are_checked() -> None:
    with pytest.raises(InvalidInput, match="log_extent"):
        CandidateRows.build([0], [PLAZA], [0.0], log_extent=[-0.1])
    with pytest.raises(InvalidInput, match="extent_ref_width_m"):
        AssociationConfig.default(extent_ref_width_m=0.0)
    assert not AssociationConfig.paper().surface_extent
    with pytest.raises(InvalidInput, match="surface_extent"):
        AssociationConfig.paper(surface_extent=True)
