"""An OSM map in a local ENU frame: buildings, paths and their spatial queries."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
import shapely

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame
from pgg.osm.bbox import bbox_polygon_enu, validate_bbox
from pgg.osm.features import FeatureKind, FeatureSet
from pgg.osm.index import EdgeIndex

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: every counter :attr:`OsmMap.stats` carries (0 when nothing happened);
#: ``skipped_duplicate`` counts the repeated copies of a building or path element
#: (way or relation) that a file holds more than once (the first copy is kept);
#: ``skipped_path_area_relation`` the path-area multipolygons (pedestrian plazas)
#: not read (:func:`pgg.osm.load_map`'s ``path_area_relations``).
STAT_KEYS = ("repaired_self_intersection", "skipped_missing_nodes", "skipped_unclosed",
             "skipped_empty_relation", "skipped_missing_members", "skipped_degenerate",
             "skipped_duplicate", "skipped_path_area_relation")


@dataclass(frozen=True)
class Candidates:
    """(observation, feature) pairs within a search radius: M rows of parallel arrays.

    Rows are sorted by ``obs_index``, then ``distance_m``.

    Attributes:
        obs_index: int64 (M,) index of the query point.
        feature_index: int64 (M,) index into the queried :class:`FeatureSet`.
        distance_m: float64 (M,) metres; 0 inside a polygon, else to the nearest
            boundary point (polygons) or centre line (ways).
        offset_enu: float64 (M, 2) nearest geometry point minus query point, ENU
            metres (zeros inside a polygon).
    """

    obs_index: IntArray
    feature_index: IntArray
    distance_m: FloatArray
    offset_enu: FloatArray

    def __post_init__(self) -> None:
        m = len(self.obs_index)
        for name, arr, shape in (("feature_index", self.feature_index, (m,)),
                                 ("distance_m", self.distance_m, (m,)),
                                 ("offset_enu", self.offset_enu, (m, 2))):
            if arr.shape != shape:
                raise InvalidInput(f"candidates.{name}", f"expected shape {shape}, got "
                                   f"{arr.shape}")

    def __len__(self) -> int:
        return len(self.obs_index)

    def counts(self, n_obs: int) -> IntArray:
        """Candidates per observation, int64 (n_obs,)."""
        return np.bincount(self.obs_index, minlength=n_obs).astype(np.int64)


def _points(values: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1 and arr.shape == (2,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InvalidInput(name, f"expected shape (N, 2) ENU metres, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(name, "must be finite (got NaN or inf)")
    return np.ascontiguousarray(arr)


def _per_point(values: npt.ArrayLike, n: int, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape != (n,)):
        raise InvalidInput(name, f"expected a scalar or shape ({n},), got {arr.shape}")
    out = np.ascontiguousarray(np.broadcast_to(arr, (n,)), dtype=np.float64)
    if not np.all(np.isfinite(out)) or np.any(out < 0.0):
        raise InvalidInput(name, "must be finite and >= 0")
    return out


@dataclass(frozen=True)
class OsmMap:
    """Buildings and paths of one map, geometry in ``frame``'s ENU metres (east, north).

    Build one with :func:`pgg.osm.load_map` or :meth:`from_features`. The spatial
    indexes are built once, at construction.

    Attributes:
        frame: the local ENU frame all geometries are in.
        buildings: building footprints ((Multi)Polygons).
        paths: highway ways (LineStrings) and areas (Polygons).
        stats: repair / skip counters from loading (keys in :data:`STAT_KEYS`).
        source: the file the map was read from, if any.
    """

    frame: EnuFrame
    buildings: FeatureSet
    paths: FeatureSet
    stats: dict[str, int] = field(default_factory=dict)
    source: Path | None = None
    _index: dict[str, EdgeIndex] = field(init=False, repr=False, compare=False)
    _bounds: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.buildings.kind != "building" or self.paths.kind != "path":
            raise InvalidInput("map", "buildings/paths feature sets have the wrong kind")
        stats = {k: 0 for k in STAT_KEYS}
        stats.update(self.stats)
        object.__setattr__(self, "stats", stats)
        object.__setattr__(self, "_index", {
            "building": EdgeIndex.build(self.buildings.geoms),
            "path": EdgeIndex.build(self.paths.geoms),
        })
        geoms = np.concatenate([self.buildings.geoms, self.paths.geoms])
        box = shapely.bounds(geoms[~shapely.is_missing(geoms)]) if len(geoms) else np.zeros((0, 4))
        box = box[np.isfinite(box).all(axis=1)]
        object.__setattr__(self, "_bounds", np.array(
            [*box[:, :2].min(axis=0), *box[:, 2:].max(axis=0)] if len(box)
            else [np.inf, np.inf, -np.inf, -np.inf], dtype=np.float64))

    @property
    def bounds_enu(self) -> tuple[float, float, float, float]:
        """``(min_e, min_n, max_e, max_n)`` of every building and way (m); an empty map's
        are ``(inf, inf, -inf, -inf)``."""
        e0, n0, e1, n1 = self._bounds.tolist()
        return e0, n0, e1, n1

    def outside(self, points_enu: npt.ArrayLike, margin_m: float) -> BoolArray:
        """Whether each ENU point (..., >= 2: east, north first) lies farther than
        ``margin_m`` outside :attr:`bounds_enu` (per axis), where nothing on the map
        can be near it; every point of an empty map is outside."""
        pts = np.asarray(points_enu, dtype=np.float64)
        e0, n0, e1, n1 = self._bounds
        out: BoolArray = ((pts[..., 0] < e0 - margin_m) | (pts[..., 0] > e1 + margin_m)
                          | (pts[..., 1] < n0 - margin_m) | (pts[..., 1] > n1 + margin_m))
        return out

    @classmethod
    def from_features(cls, frame: EnuFrame, buildings: FeatureSet, paths: FeatureSet,
                      stats: Mapping[str, int] | None = None,
                      source: Path | None = None) -> OsmMap:
        """A map from ready feature sets (handy for small maps in tests)."""
        return cls(frame=frame, buildings=buildings, paths=paths, stats=dict(stats or {}),
                   source=source)

    def features(self, kind: FeatureKind) -> FeatureSet:
        """The feature set of ``kind`` (``"building"`` or ``"path"``)."""
        if kind == "building":
            return self.buildings
        if kind == "path":
            return self.paths
        raise InvalidInput("kind", f"must be one of ['building', 'path'], got {kind!r}")

    def _edges(self, kind: FeatureKind) -> EdgeIndex:
        self.features(kind)
        return self._index[kind]

    def candidates(self, kind: Literal["building", "path"], points_enu: npt.ArrayLike,
                   radius_m: float | npt.ArrayLike, *,
                   max_candidates: int | None = None) -> Candidates:
        """Features of ``kind`` within ``radius_m`` of each point.

        Args:
            kind: ``"building"`` or ``"path"``.
            points_enu: (N, 2) query points, ENU metres.
            radius_m: search radius, metres, scalar or (N,). Larger radii cost
                time roughly in proportion to the area searched.
            max_candidates: keep only the nearest k per point (None: all).

        Returns:
            :class:`Candidates`, sorted by observation then distance.
        """
        pts = _points(points_enu, "points_enu")
        rad = _per_point(radius_m, len(pts), "radius_m")
        obs, feat, dist, off = self._edges(kind).nearest(pts, rad)
        if max_candidates is not None:
            if max_candidates < 1:
                raise InvalidInput("max_candidates", f"must be >= 1, got {max_candidates}")
            first = np.searchsorted(obs, obs, side="left")
            keep = (np.arange(len(obs)) - first) < max_candidates
            obs, feat, dist, off = obs[keep], feat[keep], dist[keep], off[keep]
        return Candidates(obs_index=obs, feature_index=feat, distance_m=dist, offset_enu=off)

    def covering(self, kind: Literal["building", "path"], points_enu: npt.ArrayLike,
                 ) -> tuple[IntArray, IntArray]:
        """Polygonal features of ``kind`` that cover each point (inside or on the boundary).

        The same features as :meth:`candidates` with radius 0 for points off every
        line feature, at a fraction of its cost (no distances).

        Args:
            kind: ``"building"`` or ``"path"``.
            points_enu: (N, 2) query points, ENU metres.

        Returns:
            ``(point_index, feature_index)`` int64 (M,) each, sorted by point, then
            feature.
        """
        return self._edges(kind).covering(_points(points_enu, "points_enu"))

    def first_hit(self, kind: Literal["building", "path"], origins: npt.ArrayLike,
                  azimuth_rad: npt.ArrayLike, max_range_m: float | npt.ArrayLike,
                  ) -> tuple[IntArray, FloatArray]:
        """First feature outline a horizontal ray from each origin crosses.

        Args:
            kind: ``"building"`` or ``"path"``.
            origins: (N, 2) ray origins, ENU metres.
            azimuth_rad: (N,) ray direction, radians CCW from East.
            max_range_m: ray length, metres, scalar or (N,).

        Returns:
            ``feature_index`` int64 (N,), -1 where nothing is hit, and ``range_m``
            (N,) metres along the ray to the first crossing (inf where nothing is
            hit). An origin inside a footprint hits that footprint's own wall.
        """
        org = _points(origins, "origins")
        az = np.asarray(azimuth_rad, dtype=np.float64)
        if az.shape != (len(org),) or not np.all(np.isfinite(az)):
            raise InvalidInput("azimuth_rad", f"expected finite shape ({len(org)},), "
                               f"got {az.shape}")
        rng = _per_point(max_range_m, len(org), "max_range_m")
        return self._edges(kind).first_hit(org, az, rng)

    def angular_extent(self, kind: Literal["building", "path"],
                       feature_index: npt.ArrayLike, origins: npt.ArrayLike,
                       ) -> tuple[FloatArray, FloatArray]:
        """Bearing interval of each feature as seen from its origin.

        Args:
            kind: ``"building"`` or ``"path"``.
            feature_index: (M,) indices into the feature set.
            origins: (M, 2) viewpoints, ENU metres.

        Returns:
            ``(az_min, az_max)`` (M,) radians CCW from East, unwrapped so that
            ``0 <= az_max - az_min <= 2 pi``; the full circle when the origin is
            inside the footprint.
        """
        idx = np.asarray(feature_index, dtype=np.int64).reshape(-1)
        org = _points(origins, "origins") if len(idx) else np.zeros((0, 2))
        if org.shape != (len(idx), 2):
            raise InvalidInput("origins", f"expected shape ({len(idx)}, 2), got {org.shape}")
        n = len(self.features(kind))
        if np.any((idx < 0) | (idx >= n)):
            raise InvalidInput("feature_index", f"must lie in [0, {n})")
        return self._edges(kind).angular_extent(idx, org)

    def clip(self, bbox: Sequence[float]) -> OsmMap:
        """Features intersecting ``bbox`` = (min_lon, min_lat, max_lon, max_lat), degrees.

        The clipped map keeps this map's frame, so ENU coordinates stay comparable.
        """
        box = bbox_polygon_enu(self.frame, validate_bbox(bbox))
        keep_b = shapely.intersects(self.buildings.geoms, box)
        keep_p = shapely.intersects(self.paths.geoms, box)
        return OsmMap(frame=self.frame, buildings=self.buildings.subset(keep_b),
                      paths=self.paths.subset(keep_p), stats=dict(self.stats),
                      source=self.source)

    def summary(self) -> dict[str, object]:
        """Counts for ``pgg map info``: buildings, named, paths by usage and surface, stats."""
        by_usage: dict[str, int] = {}
        for u in self.paths.usage:
            by_usage[u] = by_usage.get(u, 0) + 1
        surfaces: dict[str, int] = {}
        for s in self.paths.surface:
            if s is not None:
                surfaces[s] = surfaces.get(s, 0) + 1
        return {
            "source": str(self.source) if self.source else None,
            "origin": {"lat_deg": self.frame.lat0_deg, "lon_deg": self.frame.lon0_deg},
            "buildings": len(self.buildings),
            "named_buildings": sum(1 for t in self.buildings.tags if t.get("name")),
            "paths": len(self.paths),
            "path_areas": int(np.count_nonzero(self.paths.is_area)),
            "paths_by_usage": dict(sorted(by_usage.items(), key=lambda kv: -kv[1])),
            "surfaces": dict(sorted(surfaces.items(), key=lambda kv: -kv[1])),
            "stats": dict(self.stats),
        }
