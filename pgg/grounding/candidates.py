"""A map's candidate query turned into :class:`CandidateRows` for the association.

:func:`candidate_rows` queries the candidates of each observation and adds what
the association's options ask for: path half-widths (``path_areas``), bearing and
occlusion flags of buildings (``visibility``), path wedge coverage
(``path_wedge``), rows leaked to touching ways (``mask_leak``) and surface extent
ratios (``surface_extent``), around every depth hypothesis under ``depth_bleed``.
The geometric tests themselves are in :mod:`pgg.grounding.feature_geometry`.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from pgg.grounding.config import AssociationConfig
from pgg.grounding.feature_geometry import (
    MIN_REACH_M,
    OCCLUSION_TOLERANCE_M,
    VISIBILITY_MARGIN_RAD,
    VISIBILITY_RAYS,
    WEDGE_SIGMAS,
    bearing_overlap,
    extent_ratios,
    path_half_widths_m,
    path_sizes,
    pose_margin_rad,
    skip_home_walls,
    touching_paths,
    wedge_coverage,
)
from pgg.grounding.likelihood import bleed_observations, search_radius_m
from pgg.grounding.observations import CandidateRows, Observations
from pgg.grounding.strides import view_rows
from pgg.osm import OsmMap

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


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
    (:func:`pgg.grounding.feature_geometry.skip_home_walls`). With ``view`` ((N,),
    :func:`pgg.grounding.strides.view_rows`) a pair of observation o is decided by
    the rays of observation ``view[o]`` (its camera and bearing interval), which run
    as far as any observation they stand for needs.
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
    track and interval (:func:`pgg.grounding.strides.view_rows`); every depth
    hypothesis of an observation shares its view.
    """
    view = (view_rows(obs.track_index, obs.t_s, config.visibility_stride_s)
            if config.visibility_stride_s > 0.0 and obs.camera_enu is not None else None)
    if (config.depth_bleed and obs.camera_enu is not None and len(obs)
            and (kind == "path" or config.bleed_buildings)):
        n = len(obs)
        hyp = bleed_observations(obs, config)
        rows = _candidate_rows(osm_map, kind, hyp, config,
                               None if view is None else np.tile(view, len(hyp) // n))
        return rows.of_observations(hyp, n)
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
