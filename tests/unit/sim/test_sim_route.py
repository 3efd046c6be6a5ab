"""Where a simulated route starts: near buildings, also on a map whose walkable network
is mostly far from any (a whole country's mountain tracks)."""

from __future__ import annotations

import numpy as np
import shapely

from pgg.geo import EnuFrame
from pgg.osm.features import FeatureSet, osm_key
from pgg.osm.map import OsmMap
from pgg.sim.route import build_graph, random_route

SEEDS = range(20)


def _line(x1: float, y: float = 0.0) -> shapely.LineString:
    """A way from (0, y) to (x1, y), a vertex every 10 m."""
    xs = np.arange(0.0, x1 + 1.0, 10.0)
    return shapely.LineString(np.column_stack([xs, np.full_like(xs, y)]))


def _map(houses: list[shapely.Polygon], lanes: list[shapely.LineString] = []) -> OsmMap:  # noqa: B006
    """A 5 km footway along x, the separate ``lanes`` and ``houses``."""
    ways = [_line(5000.0), *lanes]
    keys = [osm_key("way", i + 1) for i in range(len(houses))]
    buildings = FeatureSet.from_tags("building", keys, houses,
                                     [{"building": "house"}] * len(houses))
    paths = FeatureSet.from_tags("path", [osm_key("way", 9000 + i) for i in range(len(ways))],
                                 ways, [{"highway": "footway"}] * len(ways))
    return OsmMap.from_features(EnuFrame(47.14, 9.52, 0.0), buildings, paths)


def _row(length_m: float) -> list[shapely.Polygon]:
    """Houses 8 m beside the track's first ``length_m`` metres."""
    return [shapely.box(x, 8.0, x + 8.0, 16.0) for x in np.arange(0.0, length_m, 12.0)]


def _start_to_building_m(osm_map: OsmMap, start_range_m: float | None, seed: int) -> float:
    graph = build_graph(osm_map, ("footway",))
    route = random_route(osm_map, graph, 50.0, np.random.default_rng(seed),
                         start_range_m=start_range_m)
    near = osm_map.candidates("building", route.xy[0], 10_000.0)
    return float(near.distance_m.min())


def test_a_start_far_from_every_building_is_drawn_again_near_one() -> None:
    hills = _map(_row(100.0))  # 100 m of houses along 5 km of track
    before = [_start_to_building_m(hills, None, s) for s in SEEDS]
    assert sum(d > 200.0 for d in before) >= 15  # the track's far end, mostly
    after = [_start_to_building_m(hills, 200.0, s) for s in SEEDS]
    assert max(after) <= 40.0


def test_the_redrawn_start_may_lie_on_another_network_where_houses_crowd() -> None:
    """The network with the most buildings times the square root of its length is the
    5 km track with three lone huts (4 x 71 against the lane's 7 x 14); a start there
    sees none mostly, and the redraw favours the lane's row of houses."""
    huts = [shapely.box(x, 8.0, x + 4.0, 12.0) for x in (1000.0, 2500.0, 4000.0)]
    row = [shapely.box(x, 2008.0, x + 8.0, 2016.0) for x in np.arange(0.0, 210.0, 35.0)]
    hills = _map(huts + row, lanes=[_line(210.0, y=2000.0)])
    graph = build_graph(hills, ("footway",))
    first = [random_route(hills, graph, 50.0, np.random.default_rng(s)).xy[0] for s in SEEDS]
    starts = [random_route(hills, graph, 50.0, np.random.default_rng(s),
                           start_range_m=200.0).xy[0] for s in SEEDS]
    assert all(y == 0.0 for _, y in first)  # the old draw: always the track
    redrawn = [b for a, b in zip(first, starts, strict=True) if not np.array_equal(a, b)]
    assert len(redrawn) >= 10
    assert sum(y == 2000.0 for _, y in redrawn) > 0.5 * len(redrawn)
    assert all(len(hills.candidates("building", xy, 200.0).obs_index) for xy in starts)


def test_a_start_with_a_building_in_range_keeps_its_draw() -> None:
    """Where every vertex sees a building the rule draws nothing more: the same routes."""
    town = _map(_row(5000.0))
    graph = build_graph(town, ("footway",))
    for seed in SEEDS:
        a = random_route(town, graph, 300.0, np.random.default_rng(seed), start_range_m=200.0)
        b = random_route(town, graph, 300.0, np.random.default_rng(seed))
        assert np.array_equal(a.xy, b.xy) and np.array_equal(a.way, b.way)


def test_no_building_near_the_network_keeps_the_first_draw() -> None:
    """Nothing to fall back to: the route starts where it was drawn."""
    far = _map([shapely.box(0.0, 900.0, 10.0, 910.0)])  # a hut 900 m off the track
    graph = build_graph(far, ("footway",))
    for seed in range(5):
        a = random_route(far, graph, 50.0, np.random.default_rng(seed), start_range_m=200.0)
        b = random_route(far, graph, 50.0, np.random.default_rng(seed))
        assert np.array_equal(a.xy, b.xy)
