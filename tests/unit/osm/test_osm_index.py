"""EdgeIndex ray crossings against GEOS's own STRtree 'intersects' query."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely

from pgg.osm import OsmMap, load_map
from pgg.osm.index import EdgeIndex

DATA = Path(__file__).resolve().parents[2] / "data" / "osm"


@pytest.fixture(scope="module")
def vaduz() -> OsmMap:
    return load_map(DATA / "vaduz_centre.osm.gz")


def _rays(index: EdgeIndex, case: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Ray (origin, end) pairs, including the degenerate ones the numpy test leaves to GEOS."""
    rng = np.random.default_rng(seed)
    j = rng.integers(0, len(index.a), n)
    scale = rng.choice([0.5, 1.0, 2.0], n)[:, None]
    if case == "random":
        lo, hi = index.a.min(axis=0), index.a.max(axis=0)
        origins = rng.uniform(lo, hi, (n, 2))
        az = rng.uniform(-np.pi, np.pi, n)
        return origins, origins + rng.uniform(0.0, 300.0, n)[:, None] * np.column_stack(
            [np.cos(az), np.sin(az)])
    if case == "vertex_to_vertex":  # through shared corners, touching
        k = rng.integers(0, len(index.a), n)
        return index.a[j], index.a[j] + scale * (index.a[k] - index.a[j])
    if case == "along_edge":  # collinear with an edge, from its start or before it
        start = index.a[j] - rng.choice([0.0, 1.0], n)[:, None] * index.d[j]
        return start, start + scale * index.d[j]
    if case == "zero_length":
        return index.a[j], index.a[j].copy()
    raise AssertionError(case)


@pytest.mark.parametrize("kind", ["building", "path"])
@pytest.mark.parametrize("case", ["random", "vertex_to_vertex", "along_edge", "zero_length"])
def test_crossing_equals_geos_intersects_query(vaduz: OsmMap, kind: str, case: str) -> None:
    index = vaduz._edges(kind)  # type: ignore[arg-type]
    origins, ends = _rays(index, case, 2000, 5)
    rays = shapely.linestrings(np.stack([origins, ends], axis=1))
    expected = index.edge_tree.query(rays, predicate="intersects")
    qi, ei = index._crossing(origins, ends)
    np.testing.assert_array_equal(qi, expected[0])  # same pairs, same (tree) order
    np.testing.assert_array_equal(ei, expected[1])


def test_crossing_hand_worked() -> None:
    # a unit square's edges; rays: crossing, touching a corner, missing, along an edge
    square = shapely.Polygon([(0, 0), (1, 0), (1, 1), (0, 1)])
    index = EdgeIndex.build(np.array([square], dtype=object))
    origins = np.array([[-1.0, 0.5], [-1.0, -1.0], [-1.0, 2.0], [0.0, 0.0]])
    ends = np.array([[2.0, 0.5], [0.0, 0.0], [2.0, 3.0], [0.5, 0.0]])
    qi, ei = index._crossing(origins, ends)
    pairs = {(int(q), (tuple(index.a[e]), tuple(index.b[e]))) for q, e in zip(qi, ei,
                                                                           strict=True)}
    assert {q for q, _ in pairs} == {0, 1, 3}
    assert sum(q == 0 for q, _ in pairs) == 2  # enters and leaves
    assert (0, ((1.0, 0.0), (1.0, 1.0))) in pairs
