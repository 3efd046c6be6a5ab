"""Geometry of OSM features as the association tests it: widths, bearings, occlusion.

Path half widths and surface sizes (cached per feature set), ways whose surfaces
touch, bearing-interval overlap and coverage, the bearing margin of a pose error,
the occlusion test and seeing through a camera's own footprint. They are plain
functions of arrays (a few take the map for its ray casts), so they are tested
without the association; :mod:`pgg.grounding.candidates` applies them to a map's
candidate rows.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from typing import Generic, TypeVar

import numpy as np
import numpy.typing as npt
import shapely

from pgg.grounding.config import (
    DEFAULT_PATH_WIDTH_M,
    FALLBACK_PATH_WIDTH_M,
    LANE_WIDTH_M,
    AssociationConfig,
)
from pgg.osm import FeatureSet, OsmMap

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
T = TypeVar("T")

TWO_PI = 2.0 * math.pi
#: Slack (m) of the occlusion test: a wall closer than the target by less than
#: this does not count (the target itself lies on a wall).
OCCLUSION_TOLERANCE_M = 3.0
#: Rays fanned across a building detection's bearing interval for the occlusion test.
VISIBILITY_RAYS = 7
#: The fan is widened by this much on each side (rad): about 2 sigma of a robot's
#: heading error, so a heading off by a degree does not hide a narrow facade.
VISIBILITY_MARGIN_RAD = math.radians(2.0)
#: Standard deviations of the cross-ray pose error by which a path detection's
#: bearing interval is shrunk before its coverage is measured (``path_wedge``).
WEDGE_SIGMAS = 2.0
#: Step (m) past a home footprint's wall before a ray is cast on (``passage``).
PASSAGE_STEP_M = 0.01
#: Times a ray may leave its home footprint (a concave one is crossed again).
PASSAGE_PASSES = 2
#: Smallest reach (m) of ``surface_extent``'s visible-ground disc (a point at the camera).
MIN_REACH_M = 1.0


def half_widths_m(usage: Sequence[str], width_m: FloatArray, lanes: IntArray,
                  is_area: npt.NDArray[np.bool_]) -> FloatArray:
    """Half width (m) of each path: ``width`` tag, else lanes * 3 m, else per highway type.

    Area paths (``area=yes`` polygons) get 0: their polygon distance is already 0 inside.
    """
    by_type = np.array([DEFAULT_PATH_WIDTH_M.get(u, FALLBACK_PATH_WIDTH_M) for u in usage],
                       dtype=np.float64).reshape(len(width_m))
    width = np.where(np.isfinite(width_m), width_m,
                     np.where(lanes > 0, lanes * LANE_WIDTH_M, by_type))
    out: FloatArray = np.where(is_area, 0.0, 0.5 * width)
    return out


def path_half_widths_m(paths: FeatureSet) -> FloatArray:
    """:func:`half_widths_m` of a path feature set, float64 (F,), computed once per
    set (read-only)."""
    return _HALF_WIDTHS.get(paths, None, lambda: _frozen(
        half_widths_m(paths.usage, paths.width_m, paths.lanes, paths.is_area)))


def _frozen(values: FloatArray) -> FloatArray:
    values.setflags(write=False)
    return values


def bearing_overlap(a_min: FloatArray, a_max: FloatArray, b_min: FloatArray,
                    b_max: FloatArray) -> BoolArray:
    """Whether bearing intervals A and B (rad, CCW from East, min -> max CCW) overlap.

    An interval whose max is below its min wraps through 2 pi; one spanning 2 pi
    or more is the full circle.
    """
    def width(lo: FloatArray, hi: FloatArray) -> FloatArray:
        w = hi - lo
        return np.where(w >= TWO_PI, TWO_PI, np.mod(w, TWO_PI))

    wa, wb = width(a_min, a_max), width(b_min, b_max)
    out: BoolArray = ((np.mod(b_min - a_min, TWO_PI) <= wa)
                      | (np.mod(a_min - b_min, TWO_PI) <= wb))
    return out


class _PerFeatureSet(Generic[T]):
    """Values computed once per path feature set (by identity) and parameter, for the
    last few sets (a service holds one map; tests load several)."""

    def __init__(self, size: int = 4) -> None:
        self._items: OrderedDict[tuple[int, Hashable], tuple[FeatureSet, T]] = OrderedDict()
        self._size = size

    def get(self, paths: FeatureSet, param: Hashable, compute: Callable[[], T]) -> T:
        """The cached value for ``(paths, param)``, else ``compute()`` (then cached)."""
        key = (id(paths), param)
        hit = self._items.get(key)
        if hit is not None and hit[0] is paths:
            self._items.move_to_end(key)
            return hit[1]
        value = compute()
        self._items[key] = (paths, value)
        while len(self._items) > self._size:
            self._items.popitem(last=False)
        return value


_TOUCHING: _PerFeatureSet[tuple[IntArray, IntArray]] = _PerFeatureSet()
_SIZES: _PerFeatureSet[tuple[FloatArray, FloatArray, FloatArray]] = _PerFeatureSet()
_HALF_WIDTHS: _PerFeatureSet[FloatArray] = _PerFeatureSet()


def touching_paths(paths: FeatureSet, gap_m: float) -> tuple[IntArray, IntArray]:
    """Ways whose surfaces touch, as CSR: way f touches ``nb[ptr[f]:ptr[f + 1]]``.

    A surface is the centre line buffered by half the way's width (flat caps; an
    area way's polygon); two surfaces touch when they lie within ``gap_m``: a
    sidewalk and its road, two consecutive ways of one street. Computed once
    per feature set (an STRtree ``dwithin`` query) and cached.

    Returns:
        ``(ptr (F + 1,), nb (E,))`` int64, symmetric, no way touching itself.
    """
    return _TOUCHING.get(paths, gap_m, lambda: _touching(paths, gap_m))


def _touching(paths: FeatureSet, gap_m: float) -> tuple[IntArray, IntArray]:
    n = len(paths.keys)
    if n:
        surface = np.where(paths.is_area, paths.geoms,
                           shapely.buffer(paths.geoms, np.maximum(path_half_widths_m(paths),
                                                                  0.25), cap_style="flat"))
        a, b = shapely.STRtree(surface).query(surface, predicate="dwithin", distance=gap_m)
        keep = a != b
        a, b = a[keep].astype(np.int64), b[keep].astype(np.int64)
        order = np.lexsort((b, a))
        a, b = a[order], b[order]
    else:
        a = b = np.zeros(0, dtype=np.int64)
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(a, minlength=n), out=ptr[1:])
    return ptr, b


def path_sizes(paths: FeatureSet) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(area_m2, length_m, width_m)`` (F,) of each way's surface, cached per feature set.

    An area way's polygon area (length and width NaN); a line way's centre-line
    length and full width (:func:`path_half_widths_m`), area NaN.
    """
    return _SIZES.get(paths, None, lambda: _sizes(paths))


def _sizes(paths: FeatureSet) -> tuple[FloatArray, FloatArray, FloatArray]:
    is_area = np.asarray(paths.is_area, dtype=np.bool_)
    geoms = np.asarray(paths.geoms)
    area = np.where(is_area, shapely.area(geoms), np.nan).astype(np.float64)
    length = np.where(is_area, np.nan, shapely.length(geoms)).astype(np.float64)
    width = np.where(is_area, np.nan, 2.0 * path_half_widths_m(paths)).astype(np.float64)
    return area, length, width


def extent_ratios(area_m2: FloatArray, length_m: FloatArray, width_m: FloatArray,
                  reach_m: FloatArray, ref_width_m: float) -> FloatArray:
    """Visible surface of each candidate over a reference way's, at least 1 (``surface_extent``).

    Given that a detection is of surface S, its grounded point lies anywhere on
    S's visible ground, so its density is about 1 / (that area). A path mask's
    median depth is the middle of the ground it shows, so that ground lies within
    about the observed range ``R`` (``reach_m``) of the camera: an area way shows
    at most ``min(area, pi R^2)`` of itself, a line way ``width * min(length,
    2R)``; the reference is a way ``ref_width_m`` wide crossing that disc,
    ``ref_width_m * 2R``. A plaza the camera stands on then explains a point 24 m
    away 4.7 times worse than a street does (``pi R / (2 ref_width_m)``), a point
    5 m away as well.

    Args:
        area_m2: (M,) polygon area of area ways, NaN for line ways.
        length_m, width_m: (M,) length and full width (m) of line ways, NaN for areas.
        reach_m: (M,) ``R`` (m), > 0.
        ref_width_m: the reference way's width (m), > 0.

    Returns:
        float64 (M,) ``max(1, A / (ref_width_m * 2R))``.
    """
    span = 2.0 * reach_m
    seen = np.where(np.isnan(area_m2),
                    np.nan_to_num(width_m) * np.minimum(np.nan_to_num(length_m), span),
                    np.minimum(np.nan_to_num(area_m2), math.pi * reach_m ** 2))
    out: FloatArray = np.maximum(1.0, seen / (ref_width_m * span))
    return out


def wedge_coverage(az_min: FloatArray, az_max: FloatArray, f_min: FloatArray,
                   f_max: FloatArray, shrink_rad: FloatArray | float = 0.0) -> FloatArray:
    """Fraction of each bearing interval A (rad, CCW) that interval F covers, in [0, 1].

    A path detection's box is the bounding box of the way's visible ground, widened
    by the way's half width, so the way itself spans the box's bearings: A is first
    shrunk by ``shrink_rad`` on each side (the widening plus the heading error); an
    interval that shrinks to nothing is fully covered (it says nothing). Intervals
    follow :func:`bearing_overlap`'s convention (max below min wraps; width >= 2 pi
    is the full circle).
    """
    def width(lo: FloatArray, hi: FloatArray) -> FloatArray:
        w = hi - lo
        return np.where(w >= TWO_PI, TWO_PI, np.mod(w, TWO_PI))

    wa = width(az_min, az_max) - 2.0 * np.asarray(shrink_rad)
    lo_a = az_min + np.asarray(shrink_rad)
    wf = width(f_min, f_max)
    f_lo = np.mod(f_min - lo_a, TWO_PI)  # F in A's frame: A = [0, wa]
    f_hi = f_lo + wf
    over = (np.maximum(0.0, np.minimum(wa, f_hi) - f_lo)
            + np.maximum(0.0, np.minimum(wa, f_hi - TWO_PI)))
    out: FloatArray = np.where(wa > 0.0, np.clip(over / np.where(wa > 0.0, wa, 1.0), 0.0, 1.0),
                               1.0)
    return out


def pose_margin_rad(ray_enu: FloatArray, cov_enu: FloatArray,
                    sigmas: float = WEDGE_SIGMAS) -> FloatArray:
    """Bearing error (rad, (N,)) of a camera whose pose is off by the observation's spread.

    ``sigmas`` standard deviations of the observed point's cross-ray position error
    (``cov_enu`` (N, 2, 2) m^2, across ``ray_enu`` (N, 2) from the camera, m) seen at
    the observed range, at least :data:`VISIBILITY_MARGIN_RAD` (the heading error):
    a facade 8 m away seen from a camera 2 m off shifts by 14 degrees.
    """
    rng = np.maximum(np.hypot(ray_enu[:, 0], ray_enu[:, 1]), 1.0)
    t_e, t_n = -ray_enu[:, 1] / rng, ray_enu[:, 0] / rng
    var_t = (cov_enu[:, 0, 0] * t_e ** 2 + 2.0 * cov_enu[:, 0, 1] * t_e * t_n
             + cov_enu[:, 1, 1] * t_n ** 2)
    out: FloatArray = np.maximum(VISIBILITY_MARGIN_RAD,
                                 np.arctan2(sigmas * np.sqrt(np.maximum(var_t, 0.0)), rng))
    return out


def occluded(candidate: IntArray, hit: IntArray, hit_range_m: FloatArray,
             target_range_m: FloatArray, tol_m: float = OCCLUSION_TOLERANCE_M) -> BoolArray:
    """Whether another footprint (``hit`` != -1, != ``candidate``) comes first on the ray."""
    out: BoolArray = (hit >= 0) & (hit != candidate) & (hit_range_m < target_range_m - tol_m)
    return out


def skip_home_walls(osm_map: OsmMap, origins: FloatArray, azimuth: FloatArray,
                    far: FloatArray, hit: IntArray, rng: FloatArray, home: IntArray,
                    passes: int = PASSAGE_PASSES) -> IntArray:
    """First hits (R,) once each ray's own ``home`` footprint (-1 none) is seen through.

    A camera inside a footprint stands in a passage or an arcade under it (or its
    pose error put it there): that footprint's walls are not a facade in front of
    the others (``passage``). A ray whose first hit is its home footprint is cast on
    from just past that wall, up to ``passes`` times (a concave home is left again);
    one that still ends on its home footprint keeps it.

    Args:
        osm_map: the map.
        origins: (R, 2) ray origins, ENU metres; azimuth: (R,) rad CCW from East.
        far: (R,) ray lengths (m); hit, rng: (R,) first hits and their ranges (m).
        home: (R,) index of the footprint containing each origin, -1 none.
    """
    hit, rng = hit.copy(), rng.copy()
    start = np.zeros(len(hit))
    for _ in range(passes):
        redo = np.flatnonzero((home >= 0) & (hit == home))
        if not len(redo):
            break
        start[redo] += rng[redo] + PASSAGE_STEP_M
        left = far[redo] - start[redo]
        go = redo[left > 0.0]
        hit[redo[left <= 0.0]] = -1
        if not len(go):
            break
        unit = np.column_stack([np.cos(azimuth[go]), np.sin(azimuth[go])])
        hit[go], rng[go] = osm_map.first_hit("building", origins[go] + start[go, None] * unit,
                                             azimuth[go], far[go] - start[go])
    return hit


def prepare_map(osm_map: OsmMap, config: AssociationConfig) -> None:
    """Compute now what grounding on ``osm_map`` computes once, on first use: the
    ways' half widths, sizes and touching pairs (``config.mask_leak_gap_m``), the
    buildings' addresses and both sets' key lookups.

    On a country's map (Liechtenstein: 17,638 buildings, 7,506 ways) that first
    use costs ~0.5 s, which a stage would otherwise spend inside the first window
    after a start or a map swap.
    """
    paths = osm_map.paths
    path_half_widths_m(paths)
    path_sizes(paths)
    touching_paths(paths, config.mask_leak_gap_m)
    for feats in (osm_map.buildings, paths):
        feats.index_of_key  # noqa: B018  (a cached property: computed here, once)
        feats.addresses  # noqa: B018
