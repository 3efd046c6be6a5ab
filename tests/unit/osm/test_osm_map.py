"""Spatial queries of OsmMap checked against brute-force shapely oracles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame
from pgg.osm import FeatureSet, OsmMap, load_map, osm_key

DATA = Path(__file__).resolve().parents[2] / "data" / "osm"


@pytest.fixture(scope="module")
def vaduz() -> OsmMap:
    return load_map(DATA / "vaduz_centre.osm.gz")


def _query_points(m: OsmMap, kind: str, n: int, seed: int) -> np.ndarray:
    """Random points near features, points inside polygons, and far-away points."""
    rng = np.random.default_rng(seed)
    geoms = m.features(kind).geoms  # type: ignore[arg-type]
    picked = geoms[rng.integers(0, len(geoms), n)]
    anchor = shapely.get_coordinates(shapely.point_on_surface(picked))
    near = anchor + rng.normal(0.0, 20.0, anchor.shape)
    inside = anchor[: n // 4]
    far = np.array([[1e5, 1e5], [-5e4, 2e4]])
    return np.concatenate([near, inside, far])


def _brute_force(m: OsmMap, kind: str, pts: np.ndarray, radius: np.ndarray) -> dict:
    geoms = m.features(kind).geoms  # type: ignore[arg-type]
    d = shapely.distance(shapely.points(pts)[:, None], geoms[None, :])
    obs, feat = np.nonzero(d <= radius[:, None])
    return {(int(o), int(f)): float(d[o, f]) for o, f in zip(obs, feat, strict=True)}


@pytest.mark.parametrize(("kind", "radius", "seed"), [
    ("building", 30.0, 0), ("building", 5.0, 1), ("path", 30.0, 2), ("path", 12.0, 3),
    ("building", "per-point", 4),
])
def test_candidates_match_brute_force(vaduz: OsmMap, kind: str, radius: object,
                                      seed: int) -> None:
    pts = _query_points(vaduz, kind, 400, seed)
    rng = np.random.default_rng(seed)
    rad = rng.uniform(0.0, 40.0, len(pts)) if radius == "per-point" \
        else np.full(len(pts), float(radius))  # type: ignore[arg-type]
    cand = vaduz.candidates(kind, pts, rad)  # type: ignore[arg-type]
    oracle = _brute_force(vaduz, kind, pts, rad)
    got = {(int(o), int(f)): float(d) for o, f, d in
           zip(cand.obs_index, cand.feature_index, cand.distance_m, strict=True)}
    assert set(got) == set(oracle)
    np.testing.assert_allclose([got[k] for k in oracle], list(oracle.values()), atol=1e-6)
    # sorted by obs, then distance
    same_obs = np.diff(cand.obs_index) == 0
    assert np.all(np.diff(cand.obs_index) >= 0)
    assert np.all(np.diff(cand.distance_m)[same_obs] >= -1e-9)
    # offsets point at the geometry and have the reported length
    geoms = vaduz.features(kind).geoms  # type: ignore[arg-type]
    tips = shapely.points(pts[cand.obs_index] + cand.offset_enu)
    np.testing.assert_allclose(shapely.distance(tips, geoms[cand.feature_index]), 0.0,
                               atol=1e-6)
    np.testing.assert_allclose(np.hypot(*cand.offset_enu.T), cand.distance_m, atol=1e-6)
    # the two far points have no candidates
    assert np.all(cand.counts(len(pts))[-2:] == 0)


def test_points_inside_have_zero_distance_and_offset(vaduz: OsmMap) -> None:
    geoms = vaduz.buildings.geoms
    pts = shapely.get_coordinates(shapely.point_on_surface(geoms))
    cand = vaduz.candidates("building", pts, 0.5)
    own = cand.feature_index == cand.obs_index
    assert own.sum() == len(pts)
    assert np.all(cand.distance_m[own] == 0.0)
    assert np.all(cand.offset_enu[own] == 0.0)


@pytest.mark.parametrize("k", [1, 3])
def test_max_candidates_keeps_nearest(vaduz: OsmMap, k: int) -> None:
    pts = _query_points(vaduz, "building", 200, 7)
    full = vaduz.candidates("building", pts, 40.0)
    top = vaduz.candidates("building", pts, 40.0, max_candidates=k)
    assert np.all(top.counts(len(pts)) == np.minimum(full.counts(len(pts)), k))
    for o in np.unique(top.obs_index)[:50]:
        np.testing.assert_allclose(top.distance_m[top.obs_index == o],
                                   full.distance_m[full.obs_index == o][:k])


@pytest.mark.parametrize(("points", "radius", "field"), [
    (np.zeros((3, 3)), 1.0, "points_enu"),
    (np.array([[np.nan, 0.0]]), 1.0, "points_enu"),
    (np.zeros((3, 2)), -1.0, "radius_m"),
    (np.zeros((3, 2)), np.ones(2), "radius_m"),
])
def test_candidates_reject_bad_input(vaduz: OsmMap, points: np.ndarray, radius: object,
                                     field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        vaduz.candidates("building", points, radius)  # type: ignore[arg-type]
    assert info.value.field == field


def test_unknown_kind(vaduz: OsmMap) -> None:
    with pytest.raises(InvalidInput, match="building"):
        vaduz.candidates("tree", np.zeros((1, 2)), 1.0)  # type: ignore[arg-type]


def test_first_hit_matches_brute_force(vaduz: OsmMap) -> None:
    rng = np.random.default_rng(11)
    n = 300
    origins = _query_points(vaduz, "path", n, 11)[:n]
    az = rng.uniform(-math.pi, math.pi, n)
    max_range = 150.0
    feat, rng_m = vaduz.first_hit("building", origins, az, max_range)
    ends = origins + max_range * np.column_stack([np.cos(az), np.sin(az)])
    rays = shapely.linestrings(np.stack([origins, ends], axis=1))
    walls = shapely.boundary(vaduz.buildings.geoms)
    hits = shapely.intersection(rays[:, None], walls[None, :])
    dist = np.where(shapely.is_empty(hits), np.inf,
                    shapely.distance(shapely.points(origins)[:, None], hits))
    expected_range = dist.min(axis=1)
    expected_feat = np.where(np.isfinite(expected_range), dist.argmin(axis=1), -1)
    np.testing.assert_allclose(rng_m, expected_range, atol=1e-6)
    # ties (two footprints sharing a wall) may pick either footprint
    sorted_d = np.sort(dist, axis=1)
    gap = np.subtract(sorted_d[:, 1], sorted_d[:, 0], out=np.full(n, np.inf),
                      where=np.isfinite(sorted_d[:, 1]))
    clear = gap > 1e-6
    assert np.array_equal(feat[clear], expected_feat[clear])
    assert np.any(feat == -1) and np.any(feat >= 0)


def _square_map() -> OsmMap:
    """Hand-made map: a 10 m square at (20..30, -5..5) and a U opening west around (0, 0)."""
    square = shapely.box(20.0, -5.0, 30.0, 5.0)
    u_shape = shapely.Polygon([(-10, -10), (10, -10), (10, 10), (-10, 10), (-10, 8),
                               (8, 8), (8, -8), (-10, -8)])
    buildings = FeatureSet.from_tags("building", [osm_key("way", 1), osm_key("way", 2)],
                                     [square, u_shape], [{"building": "yes"}] * 2)
    road = shapely.LineString([(-50.0, 20.0), (50.0, 20.0)])
    paths = FeatureSet.from_tags("path", [osm_key("way", 3)], [road],
                                 [{"highway": "footway", "width": "2 m", "lanes": "1"}])
    return OsmMap.from_features(EnuFrame(47.14, 9.52), buildings, paths)


@pytest.mark.parametrize(("origin", "feature", "az_min", "az_max"), [
    # the square from the origin: corners (20, +-5) -> atan(5/20)
    ((0.0, 0.0), 0, -math.atan2(5, 20), math.atan2(5, 20)),
    # the U around the origin, seen from inside its open courtyard: the wall
    # spans from (-10, 8) round the east side to (-10, -8): more than pi
    ((0.0, 0.0), 1, math.atan2(-8, -10), math.atan2(8, -10)),
    # the path from below: from (50, 20) to (-50, 20)
    ((0.0, 0.0), 2, math.atan2(20, 50), math.atan2(20, -50)),
])
def test_angular_extent_hand_worked(origin: tuple[float, float], feature: int,
                                    az_min: float, az_max: float) -> None:
    m = _square_map()
    kind = "path" if feature == 2 else "building"
    idx = 0 if feature == 2 else feature
    lo, hi = m.angular_extent(kind, np.array([idx]), np.array([origin]))  # type: ignore[arg-type]
    assert hi[0] - lo[0] == pytest.approx(az_max - az_min)
    assert math.cos(lo[0]) == pytest.approx(math.cos(az_min))
    assert math.sin(lo[0]) == pytest.approx(math.sin(az_min))


def test_angular_extent_full_circle_inside() -> None:
    m = _square_map()
    lo, hi = m.angular_extent("building", np.array([0]), np.array([[25.0, 0.0]]))
    assert hi[0] - lo[0] == pytest.approx(2 * math.pi)


def test_angular_extent_matches_dense_sampling(vaduz: OsmMap) -> None:
    rng = np.random.default_rng(5)
    feat = rng.integers(0, len(vaduz.buildings), 200)
    geoms = vaduz.buildings.geoms[feat]
    centre = shapely.get_coordinates(shapely.centroid(geoms))
    direction = rng.uniform(-math.pi, math.pi, len(feat))
    origins = centre + 60.0 * np.column_stack([np.cos(direction), np.sin(direction)])
    outside = ~shapely.intersects(shapely.points(origins), geoms)
    lo, hi = vaduz.angular_extent("building", feat, origins)
    for i in np.flatnonzero(outside):
        if geoms[i].geom_type != "Polygon":
            continue
        ring = shapely.segmentize(geoms[i].exterior, 0.05)
        v = shapely.get_coordinates(ring) - origins[i]
        ang = np.arctan2(v[:, 1], v[:, 0])
        ref = math.atan2(*(centre[i] - origins[i])[::-1])
        rel = (ang - ref + math.pi) % (2 * math.pi) - math.pi
        assert hi[i] - lo[i] == pytest.approx(rel.max() - rel.min(), abs=1e-3)
        assert math.cos(lo[i] - (ref + rel.min())) == pytest.approx(1.0, abs=1e-6)


def test_first_hit_hand_worked() -> None:
    m = _square_map()
    feat, rng_m = m.first_hit("building", np.array([[0.0, 0.0], [0.0, 30.0], [25.0, 0.0]]),
                              np.array([0.0, 0.0, math.pi / 2]), 100.0)
    # from the courtyard eastwards the U's inner wall at x=8 comes first
    assert list(feat) == [1, -1, 0]
    assert rng_m[0] == pytest.approx(8.0)
    assert math.isinf(rng_m[1])
    assert rng_m[2] == pytest.approx(5.0)  # from inside the square: its own wall


def test_path_features_parsed() -> None:
    m = _square_map()
    assert m.paths.width_m[0] == 2.0 and m.paths.lanes[0] == 1
    cand = m.candidates("path", np.array([[0.0, 17.0]]), 5.0)
    assert cand.distance_m == pytest.approx([3.0])
    np.testing.assert_allclose(cand.offset_enu, [[0.0, 3.0]])


def test_clip_map(vaduz: OsmMap) -> None:
    bbox = (9.520, 47.138, 9.524, 47.141)
    sub = vaduz.clip(bbox)
    assert 0 < len(sub.buildings) < len(vaduz.buildings)
    assert sub.frame == vaduz.frame
    box = shapely.Polygon(vaduz.frame.from_geodetic(
        [47.138, 47.138, 47.141, 47.141], [9.520, 9.524, 9.524, 9.520])[:, :2])
    expected = int(np.count_nonzero(shapely.intersects(vaduz.buildings.geoms, box)))
    assert len(sub.buildings) == expected
    assert set(sub.buildings.keys) <= set(vaduz.buildings.keys)


def test_covering_hand_worked() -> None:
    # two overlapping squares and a way; points: in both, on a boundary, in one, outside
    # (on the way: a line covers nothing here)
    buildings = FeatureSet.from_tags(
        "building", [osm_key("way", 1), osm_key("way", 2)],
        [shapely.box(0, 0, 10, 10), shapely.box(5, 0, 15, 10)], [{"building": "yes"}] * 2)
    paths = FeatureSet.from_tags("path", [osm_key("way", 3)],
                                 [shapely.LineString([(0, 20), (10, 20)])],
                                 [{"highway": "footway"}])
    m = OsmMap.from_features(EnuFrame(47.14, 9.52), buildings, paths)
    pts = [[7.0, 5.0], [0.0, 5.0], [2.0, 2.0], [20.0, 5.0], [5.0, 20.0]]
    obs, feat = m.covering("building", pts)
    assert list(zip(obs.tolist(), feat.tolist(), strict=True)) == [(0, 0), (0, 1), (1, 0),
                                                                   (2, 0)]
    assert len(m.covering("path", pts)[0]) == 0


def test_covering_matches_a_zero_radius_query(vaduz: OsmMap) -> None:
    # the footprints a radius-0 candidate query finds (inside, or on a wall)
    pts = np.concatenate([_query_points(vaduz, "building", 400, 5),
                          shapely.get_coordinates(vaduz.buildings.geoms[:50])])
    c = vaduz.candidates("building", pts, 0.0)
    obs, feat = vaduz.covering("building", pts)
    assert np.array_equal(obs, c.obs_index[np.lexsort((c.feature_index, c.obs_index))])
    assert set(zip(obs.tolist(), feat.tolist(), strict=True)) == set(
        zip(c.obs_index.tolist(), c.feature_index.tolist(), strict=True))
    assert len(obs) > 100
