"""A route along mapped walkable ways: the way graph and a random walk on it.

Ways that share an OSM node share a vertex coordinate, so snapping every way
vertex to a 1 cm grid joins them into one graph (ENU metres). The robot walks
the connected component with the most buildings around it (or, where its start
there would see none, another network where buildings crowd a way): at each
vertex it picks uniformly among the edges that do not turn it back, and turns
back only at a dead end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely

from pgg.errors import InvalidInput
from pgg.osm.map import OsmMap

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SNAP_M = 0.01
"""Grid that way vertices are snapped to when joining ways, metres."""
START_NETWORK_MIN_M = 200.0
"""Shortest network a redrawn start may lie on (:func:`random_route`), metres: a walk of
minutes on a shorter one would pace it back and forth."""


@dataclass(frozen=True)
class WayGraph:
    """Undirected vertex graph of the walkable ways.

    Attributes:
        xy: (V, 2) vertex coordinates, ENU metres.
        neighbours: V lists of (neighbour vertex, path feature index).
        component: int64 (V,) connected-component label of each vertex.
    """

    xy: FloatArray
    neighbours: list[list[tuple[int, int]]]
    component: IntArray


def _chains(geom: object) -> list[FloatArray]:
    kind = shapely.get_type_id(geom)
    if kind in (1, 2):
        return [shapely.get_coordinates(geom)]
    if kind == 3:
        return [shapely.get_coordinates(shapely.get_exterior_ring(geom))]
    if kind in (4, 5, 6, 7):
        return [c for part in shapely.get_parts(geom) for c in _chains(part)]
    return []


def build_graph(osm_map: OsmMap, usages: tuple[str, ...]) -> WayGraph:
    """The graph of the ways whose ``highway`` value is in ``usages``.

    Raises:
        InvalidInput: ``map`` when no walkable way with two vertices exists.
    """
    paths = osm_map.paths
    starts, ends, owners = [], [], []
    for f in range(len(paths)):
        if paths.usage[f] not in usages:
            continue
        for coords in _chains(paths.geoms[f]):
            if len(coords) >= 2:
                starts.append(coords[:-1])
                ends.append(coords[1:])
                owners.append(np.full(len(coords) - 1, f, dtype=np.int64))
    if not starts:
        present = sorted(set(paths.usage))
        hint = (f"; its ways are highway {present}: where pedestrians walk the streets, "
                "name them in ScenarioConfig.walkable_usages (pgg simulate --config-json "
                "'{\"walkable_usages\": [\"residential\", \"footway\"]}')" if present else "")
        raise InvalidInput("map", f"has no walkable ways (highway in {list(usages)}){hint}")
    a, b = np.concatenate(starts), np.concatenate(ends)
    owner = np.concatenate(owners)
    snapped = np.round(np.concatenate([a, b]) / SNAP_M).astype(np.int64)
    uniq, inverse = np.unique(snapped, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    ia, ib = inverse[: len(a)], inverse[len(a):]
    keep = ia != ib
    ia, ib, owner = ia[keep], ib[keep], owner[keep]
    n = len(uniq)
    neighbours: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    seen: set[tuple[int, int]] = set()
    for u, v, f in zip(ia.tolist(), ib.tolist(), owner.tolist(), strict=True):
        if (u, v) in seen:
            continue
        seen.update(((u, v), (v, u)))
        neighbours[u].append((v, f))
        neighbours[v].append((u, f))
    return WayGraph(xy=uniq.astype(np.float64) * SNAP_M, neighbours=neighbours,
                    component=_components(n, ia, ib))


def _components(n: int, ia: IntArray, ib: IntArray) -> IntArray:
    parent = np.arange(n)

    def find(x: int) -> int:
        root = x
        while parent[root] != root:
            root = int(parent[root])
        while parent[x] != root:
            parent[x], x = root, int(parent[x])
        return root

    for u, v in zip(ia.tolist(), ib.tolist(), strict=True):
        ru, rv = find(u), find(v)
        if ru != rv:
            parent[ru] = rv
    labels: IntArray = np.array([find(i) for i in range(n)], dtype=np.int64)
    return labels


@dataclass(frozen=True)
class Route:
    """A polyline along the ways, with the way of each segment.

    Attributes:
        xy: (K + 1, 2) vertices, ENU metres.
        way: int64 (K,) path feature index of each segment.
        s_m: (K + 1,) arc length at each vertex, metres.
    """

    xy: FloatArray
    way: IntArray
    s_m: FloatArray

    @property
    def length_m(self) -> float:
        """Total length, metres."""
        return float(self.s_m[-1])

    def at(self, s_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray, IntArray]:
        """Position (N, 2), segment heading (N,) rad CCW from East, way index (N,) at ``s_m``."""
        s = np.clip(np.asarray(s_m, dtype=np.float64).reshape(-1), 0.0, self.length_m)
        seg = np.clip(np.searchsorted(self.s_m, s, side="right") - 1, 0, len(self.way) - 1)
        d = self.xy[seg + 1] - self.xy[seg]
        frac = (s - self.s_m[seg]) / np.maximum(self.s_m[seg + 1] - self.s_m[seg], 1e-12)
        pos = self.xy[seg] + d * frac[:, None]
        return pos, np.arctan2(d[:, 1], d[:, 0]), self.way[seg]


def random_route(osm_map: OsmMap, graph: WayGraph, length_m: float,
                 rng: np.random.Generator, *, start_range_m: float | None = None) -> Route:
    """A random walk of at least ``length_m`` on the component with the most buildings.

    Components are scored by the distinct buildings within 40 m of their
    vertices times the square root of their length (at least 20 m). The start
    vertex is drawn with weight growing with the buildings nearby, so
    routes start where there is something to see. On a map whose walkable network is
    mostly far from buildings (a whole country: the network with the most buildings
    is its mountain paths, with a hut every few kilometres) that draw still lands far
    from any: with ``start_range_m`` (the camera's building range), a start with no
    building within it is drawn again among the vertices of every network at least
    :data:`START_NETWORK_MIN_M` long, weighted by the square of the buildings within
    40 m (a town's lanes rather than a lone hut), if any has one. A start that sees a
    building keeps the first draw, and the route its random numbers.

    Raises:
        InvalidInput: ``map`` when the largest component is shorter than 20 m.
    """
    comp = graph.component
    total = np.zeros(len(comp))
    for u, nbrs in enumerate(graph.neighbours):
        for v, _ in nbrs:
            total[comp[u]] += 0.5 * float(np.hypot(*(graph.xy[v] - graph.xy[u])))
    if total.max() < 20.0:
        raise InvalidInput("map", f"the largest connected walkable network is only "
                           f"{total.max():.1f} m long; need at least 20 m")
    near = osm_map.candidates("building", graph.xy, 40.0)
    pairs = np.unique(np.column_stack([comp[near.obs_index], near.feature_index]), axis=0)
    n_buildings = np.bincount(pairs[:, 0], minlength=len(comp)) if len(pairs) else \
        np.zeros(len(comp), dtype=np.int64)
    # the network with the most buildings in view, favouring longer ones
    score = np.where(total >= 20.0, (1.0 + n_buildings) * np.sqrt(total), -1.0)
    best = int(np.argmax(score))
    members = np.flatnonzero(comp == best)
    counts = near.counts(len(comp))[members]
    weights = (1.0 + counts) / float(np.sum(1.0 + counts))
    current = int(members[rng.choice(len(members), p=weights)])
    if start_range_m is not None and len(osm_map.candidates(
            "building", graph.xy[current], start_range_m).obs_index) == 0:
        crowd = near.counts(len(comp)) * (total[comp] >= START_NETWORK_MIN_M)
        if crowd.any():
            crowd_weights = crowd.astype(np.float64) ** 2
            current = int(rng.choice(len(comp), p=crowd_weights / crowd_weights.sum()))
    previous = -1
    verts, ways = [current], []
    travelled = 0.0
    while travelled < length_m:
        nbrs = graph.neighbours[current]
        options = [(v, f) for v, f in nbrs if v != previous] or nbrs
        v, f = options[int(rng.integers(len(options)))]
        travelled += float(np.hypot(*(graph.xy[v] - graph.xy[current])))
        verts.append(v)
        ways.append(f)
        previous, current = current, v
    xy = graph.xy[np.asarray(verts)]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    return Route(xy=xy, way=np.asarray(ways, dtype=np.int64), s_m=s)


def smooth_heading(heading_rad: FloatArray, window: int) -> FloatArray:
    """Moving average of an unwrapped heading over ``window`` samples (turns take time)."""
    if window <= 1 or len(heading_rad) < 2:
        return heading_rad
    unwrapped = np.unwrap(heading_rad)
    pad = window // 2
    padded = np.concatenate([np.full(pad, unwrapped[0]), unwrapped, np.full(pad, unwrapped[-1])])
    kernel = np.ones(2 * pad + 1) / (2 * pad + 1)
    result: FloatArray = np.convolve(padded, kernel, mode="valid")
    return result
