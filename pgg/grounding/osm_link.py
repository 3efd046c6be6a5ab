"""Glue between :class:`pgg.osm.OsmMap` queries and the association filter.

Turns a map's candidate query into :class:`CandidateRows` (OSM keys, path
half-widths, occlusion and bearing flags), and runs the "robot path" update from
the robot's own positions. The geometric tests are plain functions of arrays so
they are tested without a map.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from dataclasses import replace
from typing import Generic, Literal, TypeVar

import numpy as np
import numpy.typing as npt
import shapely

from pgg.grounding.association import update_beliefs
from pgg.grounding.belief import TrackBelief
from pgg.grounding.config import (
    DEFAULT_PATH_WIDTH_M,
    FALLBACK_PATH_WIDTH_M,
    LANE_WIDTH_M,
    AssociationConfig,
)
from pgg.grounding.likelihood import bleed_observations, search_radius_m
from pgg.grounding.observations import CandidateRows, Observations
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
#: Slack (in strides) of :func:`view_rows`' interval boundaries against rounding.
_STRIDE_EPS = 1e-6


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


def view_rows(track_index: IntArray, t_s: FloatArray, stride_s: float) -> IntArray:
    """The observation whose view stands for each observation (``visibility_stride_s``).

    A track's observations fall into intervals of ``stride_s`` seconds counted from
    the track's first observation; an interval's view is its earliest observation
    (the lowest index among equal times). ``stride_s`` 0: each observation is its
    own view.

    Args:
        track_index: (N,) track of each observation.
        t_s: (N,) observation times (s).
        stride_s: interval length (s), >= 0.

    Returns:
        int64 (N,) index of each observation's view, of the same track; ``out[out]
        == out``.
    """
    n = len(track_index)
    if stride_s <= 0.0 or n == 0:
        return np.arange(n, dtype=np.int64)
    order, new = _cell_runs(track_index, t_s, stride_s, from_track_start=True)
    out = np.empty(n, dtype=np.int64)
    out[order] = order[np.flatnonzero(new)][np.cumsum(new) - 1]
    return out


def _cell_runs(track_index: IntArray, t_s: FloatArray, stride_s: float,
               from_track_start: bool) -> tuple[IntArray, BoolArray]:
    """Observations sorted by (track, time, index), and where each run of one track's
    observations in one ``stride_s`` cell starts. Cells are ``floor(t / stride_s)``
    of the time since the track's first observation (``from_track_start``) or of the
    clock itself (the same cells for every track)."""
    n = len(track_index)
    order = np.lexsort((np.arange(n), t_s, track_index))
    track, t = track_index[order], t_s[order]
    head = np.ones(n, dtype=bool)
    head[1:] = track[1:] != track[:-1]
    if from_track_start:
        t = t - t[np.flatnonzero(head)][np.cumsum(head) - 1]
    # the epsilon keeps frames at exact multiples of the stride out of rounding's way
    cell = np.floor(t / stride_s + _STRIDE_EPS)
    new = head.copy()
    new[1:] |= cell[1:] != cell[:-1]
    return order, new


def _extents(osm_map: OsmMap, kind: Literal["building", "path"], fidx: IntArray,
             row: IntArray, camera_enu: FloatArray, shared: bool,
             ) -> tuple[FloatArray, FloatArray]:
    """Angular extents (rad, (M,) each) of features ``fidx`` seen from ``camera_enu[row]``.

    ``shared``: rows repeat (views shared by several observations), so each distinct
    (row, feature) pair is computed once.
    """
    if not shared:
        return osm_map.angular_extent(kind, fidx, camera_enu[row])
    pair = row * max(len(osm_map.features(kind)), 1) + fidx
    _, first, inverse = np.unique(pair, return_index=True, return_inverse=True)
    f_min, f_max = osm_map.angular_extent(kind, fidx[first], camera_enu[row[first]])
    return f_min[inverse.reshape(-1)], f_max[inverse.reshape(-1)]


def _reached_first(osm_map: OsmMap, obs: Observations, oi: IntArray, fidx: IntArray,
                   radius: FloatArray, wanted: BoolArray | None = None,
                   passage: bool = False, view: IntArray | None = None) -> BoolArray:
    """Whether some camera ray through the detection reaches candidate ``fidx`` first.

    The rays fan across the detection's bearing interval (VISIBILITY_RAYS of them),
    or one ray through the observed point when there is no interval; each runs
    to the observed range plus the search radius. Rays are cast only for the
    observations of the ``wanted`` pairs (default: all); the other pairs get False.
    Under ``passage`` a camera's own footprint does not stop its rays
    (:func:`skip_home_walls`). With ``view`` ((N,), :func:`view_rows`) a pair of
    observation o is decided by the rays of observation ``view[o]`` (its camera and
    bearing interval), which run as far as any observation they stand for needs.
    """
    assert obs.camera_enu is not None
    view = np.arange(len(obs), dtype=np.int64) if view is None else view
    src = view[oi]
    cast = np.unique(src if wanted is None else src[wanted])  # observations that need rays
    cam = obs.camera_enu[cast]
    ray = obs.point_enu[cast] - cam
    own = obs.point_enu - obs.camera_enu[view]
    need = np.full(len(obs), -np.inf)
    np.maximum.at(need, view, np.hypot(own[:, 0], own[:, 1]) + radius)
    reach = need[cast] + OCCLUSION_TOLERANCE_M
    if obs.az_min_rad is not None and obs.az_max_rad is not None:
        frac = np.linspace(0.0, 1.0, VISIBILITY_RAYS)
        lo = obs.az_min_rad[cast] - VISIBILITY_MARGIN_RAD
        az = lo[:, None] + (obs.az_max_rad[cast] + VISIBILITY_MARGIN_RAD - lo)[:, None] * frac
    else:
        az = np.arctan2(ray[:, 1], ray[:, 0])[:, None]
    k = az.shape[1]
    origins, azimuth, far = np.repeat(cam, k, axis=0), az.reshape(-1), np.repeat(reach, k)
    # One cast at full length: since the fans pair an edge only with the rays that
    # point into its span, a long ray costs little more than a short one, and a
    # short first cast plus a second one for the rays that met nothing costs more.
    hit, rng = osm_map.first_hit("building", origins, azimuth, far)
    if passage:
        # the last of overlapping footprints, as the rows of a radius-0 query did
        inside, feature = osm_map.covering("building", cam)
        home = np.full(len(cast), -1, dtype=np.int64)
        np.maximum.at(home, inside, feature)
        hit = skip_home_walls(osm_map, origins, azimuth, far, hit, rng, np.repeat(home, k))
    hits = np.full((len(obs), k), -1, dtype=np.int64)
    hits[cast] = hit.reshape(len(cast), k)
    out: BoolArray = np.any(hits[src] == fidx[:, None], axis=1)
    if wanted is not None:
        out &= wanted
    return out


def candidate_rows(osm_map: OsmMap, kind: Literal["building", "path"], obs: Observations,
                   config: AssociationConfig) -> CandidateRows:
    """Candidates of ``kind`` within each observation's search radius.

    Paths get half-widths (``path_areas``). Under ``visibility``, buildings get
    bearing flags when ``obs`` has a bearing interval (the candidate's angular
    extent seen from the camera must overlap the detection's) and occlusion flags
    (no camera ray across the detection reaches the candidate before every other
    footprint).

    Under ``depth_bleed`` (paths; buildings with ``bleed_buildings``) the
    candidates are queried around every depth hypothesis of each observation
    (:func:`pgg.grounding.likelihood.bleed_observations`) and the rows carry
    ``depth_sample``.

    With ``visibility_stride_s`` > 0 the extents and rays come from one view per
    track and interval (:func:`view_rows`); every depth hypothesis of an
    observation shares its view.
    """
    view = (view_rows(obs.track_index, obs.t_s, config.visibility_stride_s)
            if config.visibility_stride_s > 0.0 and obs.camera_enu is not None else None)
    if (config.depth_bleed and obs.camera_enu is not None and len(obs)
            and (kind == "path" or config.bleed_buildings)):
        n = len(obs)
        hyp = bleed_observations(obs, config)
        rows = _candidate_rows(osm_map, kind, hyp, config,
                               None if view is None else np.tile(view, len(hyp) // n))
        return CandidateRows(rows.obs_index % n, rows.key, rows.distance_m, rows.offset_enu,
                             rows.half_width_m, rows.occluded, rows.bearing_miss,
                             rows.obs_index // n, rows.wedge_coverage, rows.leaked,
                             rows.log_extent)
    return _candidate_rows(osm_map, kind, obs, config, view)


def _candidate_rows(osm_map: OsmMap, kind: Literal["building", "path"], obs: Observations,
                    config: AssociationConfig, view: IntArray | None = None) -> CandidateRows:
    """:func:`candidate_rows` for the points of ``obs`` as they are.

    ``view`` (N,): the observation whose camera (extents) and rays (occlusion) stand
    for each observation's; None: its own.
    """
    radius = search_radius_m(obs, config)
    cands = osm_map.candidates(kind, obs.point_enu, radius)
    feats = osm_map.features(kind)
    fidx = cands.feature_index
    oi = cands.obs_index
    half = (path_half_widths_m(feats)[fidx] if kind == "path" and config.path_areas
            else None)
    occ: BoolArray | None = None
    miss: BoolArray | None = None
    if config.visibility and kind == "building" and obs.camera_enu is not None and len(fidx):
        cam = obs.camera_enu[oi]
        if obs.az_min_rad is not None and obs.az_max_rad is not None:
            f_min, f_max = _extents(osm_map, kind, fidx, oi if view is None else view[oi],
                                    obs.camera_enu, view is not None)
            widen = (pose_margin_rad(obs.point_enu[oi] - cam, obs.cov_enu[oi])
                     if config.bearing_margin and obs.cov_enu is not None else 0.0)
            miss = ~bearing_overlap(obs.az_min_rad[oi] - widen, obs.az_max_rad[oi] + widen,
                                    f_min, f_max)
        # a candidate already missed by the bearing test needs no ray
        seen = _reached_first(osm_map, obs, oi, fidx, radius, None if miss is None else ~miss,
                              config.passage, view)
        # A candidate inside the bearing interval that no ray reaches first is hidden
        # behind another footprint (one outside it is already penalised as a miss).
        occ = ~seen if miss is None else (~seen & ~miss)
    cover: FloatArray | None = None
    if (config.path_wedge and kind == "path" and obs.camera_enu is not None
            and obs.az_min_rad is not None and obs.az_max_rad is not None and len(fidx)):
        cam = obs.camera_enu[oi]
        f_min, f_max = _extents(osm_map, kind, fidx, oi if view is None else view[oi],
                                obs.camera_enu, view is not None)
        # The box is widened by the way's half width at the mask's depth; the observed
        # range is the mask's near ground (or nearer, bled), so this shrink is lenient.
        ray = obs.point_enu[oi] - cam
        rng = np.maximum(np.hypot(ray[:, 0], ray[:, 1]), 1.0)
        # The map seen from a camera whose position and heading are off by the pose
        # error: 2 sigma of the observation's cross-ray spread, as an angle.
        margin = np.full(len(fidx), VISIBILITY_MARGIN_RAD)
        if obs.cov_enu is not None:
            t_e, t_n = -ray[:, 1] / rng, ray[:, 0] / rng
            c = obs.cov_enu[oi]
            var_t = c[:, 0, 0] * t_e ** 2 + 2.0 * c[:, 0, 1] * t_e * t_n + c[:, 1, 1] * t_n ** 2
            margin = np.maximum(margin, np.arctan2(WEDGE_SIGMAS * np.sqrt(var_t), rng))
        shrink = np.arctan2(path_half_widths_m(feats)[fidx], rng) + margin
        cover = wedge_coverage(obs.az_min_rad[oi], obs.az_max_rad[oi],
                               np.nan_to_num(f_min), np.nan_to_num(f_max), shrink)
        cover = np.where(np.isfinite(f_min), cover, 1.0)
    dist = cands.distance_m.astype(np.float64)
    off = cands.offset_enu.astype(np.float64)
    key = feats.keys[fidx]
    leaked: BoolArray | None = None
    way = fidx
    if (config.mask_leak and kind == "path" and obs.camera_enu is not None
            and obs.az_min_rad is not None and len(fidx)):
        # Each measured row (way j) also stands for every way touching j.
        ptr, nb = touching_paths(feats, config.mask_leak_gap_m)
        deg = ptr[fidx + 1] - ptr[fidx]
        src = np.repeat(np.arange(len(fidx)), deg)
        pos = np.arange(len(src)) - np.repeat(np.cumsum(deg) - deg, deg) + ptr[fidx][src]
        oi = np.concatenate([oi, oi[src]])
        way = np.concatenate([fidx, nb[pos]])
        key = feats.keys[way]
        dist, off = np.concatenate([dist, dist[src]]), np.concatenate([off, off[src]])
        half = None if half is None else np.concatenate([half, half[src]])
        cover = None if cover is None else np.concatenate([cover, cover[src]])
        leaked = np.concatenate([np.zeros(len(fidx), np.bool_), np.ones(len(src), np.bool_)])
    extent: FloatArray | None = None
    if config.surface_extent and kind == "path" and obs.camera_enu is not None and len(way):
        # Each row is scored as way ``way`` (a leaked row as the touching way); only
        # areas and ways wider than the reference can be penalised.
        area, length, width = path_sizes(feats)
        extent = np.zeros(len(way))
        big = np.flatnonzero(~(width <= config.extent_ref_width_m)[way])
        if len(big):
            ray = obs.point_enu[oi[big]] - obs.camera_enu[oi[big]]
            # The mask's median depth is the middle of the ground it shows: that
            # ground lies within about the observed range of the camera.
            reach = np.maximum(np.hypot(ray[:, 0], ray[:, 1]), MIN_REACH_M)
            w = way[big]
            extent[big] = np.log(extent_ratios(area[w], length[w], width[w], reach,
                                               config.extent_ref_width_m))
    return CandidateRows(oi.astype(np.int64), key, dist, off, half, occ, miss,
                         wedge_coverage=cover, leaked=leaked, log_extent=extent)


def associate(osm_map: OsmMap, kind: Literal["building", "path"],
              beliefs: Sequence[TrackBelief], obs: Observations,
              config: AssociationConfig) -> list[TrackBelief]:
    """Query candidates for ``obs`` and update the tracks' beliefs (one per track).

    ``window_tempering`` applies to paths only (buildings with ``temper_buildings``):
    a path's frames share a mask error for a whole window, a facade's errors (depth
    bleed, a clutter cut) change from frame to frame and the heavy tail covers them.
    """
    sample = stride_sample(obs.track_index, obs.t_s, config.association_stride_s)
    weight = None
    if sample is not None:
        keep, weight = sample
        obs = obs.subset(keep)
    rows = candidate_rows(osm_map, kind, obs, config)
    if kind == "building" and config.window_tempering and not config.temper_buildings:
        config = replace(config, window_tempering=False)
    return update_beliefs(beliefs, obs, rows, config, weight)


def stride_sample(track_index: IntArray, t_s: FloatArray, stride_s: float,
                  ) -> tuple[IntArray, FloatArray] | None:
    """One observation per track and ``stride_s`` cell of the clock (``association_stride_s``).

    The cells are ``floor(t / stride_s)`` of the observations' own clock, the same
    for every track, so tracks seen in the same frames keep the same frames. A
    cell's observation is its earliest (the lowest index among equal times) and
    stands for all of the track's observations in that cell.

    Args:
        track_index: (N,) track of each observation.
        t_s: (N,) observation times (s).
        stride_s: cell length (s), >= 0.

    Returns:
        ``(keep, weight)``: int64 indices of the kept observations in their input
        order and how many observations each stands for (>= 1, summing to N); None
        when nothing would be dropped (``stride_s`` 0, or one observation per cell).
    """
    n = len(track_index)
    if stride_s <= 0.0 or n < 2:
        return None
    order, head = _cell_runs(track_index, t_s, stride_s, from_track_start=False)
    starts = np.flatnonzero(head)
    if len(starts) == n:
        return None
    keep = order[starts]
    weight = np.diff(np.append(starts, n)).astype(np.float64)
    back = np.argsort(keep)
    return keep[back].astype(np.int64), weight[back]


def own_path_update(osm_map: OsmMap, belief: TrackBelief, t_s: npt.ArrayLike,
                    robot_enu: npt.ArrayLike, config: AssociationConfig,
                    cov_enu: npt.ArrayLike | None = None) -> TrackBelief:
    """Update the robot's own "path under the robot" track from its positions.

    Needs no detection: each pose is an observation of the path the robot is on.
    Returns ``belief`` unchanged when ``config.own_path`` is off.

    Args:
        osm_map: the map.
        belief: the robot-path track's state.
        t_s: (N,) pose times (s).
        robot_enu: (N, 2) robot positions, ENU metres.
        config: association parameters.
        cov_enu: (N, 2, 2) pose covariances (m^2), or None.
    """
    return own_path_updates(osm_map, [belief], [t_s], [robot_enu], config,
                            None if cov_enu is None else [cov_enu])[0]


def own_path_updates(osm_map: OsmMap, beliefs: Sequence[TrackBelief],
                     t_s: Sequence[npt.ArrayLike], robot_enu: Sequence[npt.ArrayLike],
                     config: AssociationConfig,
                     cov_enu: Sequence[npt.ArrayLike] | None = None) -> list[TrackBelief]:
    """:func:`own_path_update` of several robot-path tracks (one per window) in one
    association update: track k from ``t_s[k]``, ``robot_enu[k]``, ``cov_enu[k]``."""
    if not config.own_path:
        return list(beliefs)
    times = [np.asarray(t, dtype=np.float64).reshape(-1) for t in t_s]
    track = np.repeat(np.arange(len(times), dtype=np.int64), [len(t) for t in times])
    obs = Observations.build(track, np.concatenate(times) if times else np.zeros(0),
                             np.concatenate([np.asarray(p, np.float64).reshape(-1, 2)
                                             for p in robot_enu]) if times else
                             np.zeros((0, 2)),
                             None if cov_enu is None else
                             np.concatenate([np.asarray(c, np.float64).reshape(-1, 2, 2)
                                             for c in cov_enu]))
    return associate(osm_map, "path", beliefs, obs, config)
