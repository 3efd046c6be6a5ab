"""Glue between :class:`pgg.osm.OsmMap` queries and the association filter.

Turns a map's candidate query into :class:`CandidateRows` (OSM keys, path
half-widths, occlusion and bearing flags), and runs the "robot path" update from
the robot's own positions. The geometric tests are plain functions of arrays so
they are tested without a map.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

from pgg.grounding.association import update_beliefs
from pgg.grounding.belief import TrackBelief
from pgg.grounding.config import (
    DEFAULT_PATH_WIDTH_M,
    FALLBACK_PATH_WIDTH_M,
    LANE_WIDTH_M,
    AssociationConfig,
)
from pgg.grounding.likelihood import search_radius_m
from pgg.grounding.observations import CandidateRows, Observations
from pgg.osm import FeatureSet, OsmMap

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

TWO_PI = 2.0 * math.pi
#: Slack (m) of the occlusion test: a wall closer than the target by less than
#: this does not count (the target itself lies on a wall).
OCCLUSION_TOLERANCE_M = 3.0
#: Rays fanned across a building detection's bearing interval for the occlusion test.
VISIBILITY_RAYS = 7
#: The fan is widened by this much on each side (rad): about 2 sigma of a robot's
#: heading error, so a heading off by a degree does not hide a narrow facade.
VISIBILITY_MARGIN_RAD = math.radians(2.0)
#: First stage of the visibility ray cast (m); see :func:`_reached_first`.
RAY_CASCADE_M = 30.0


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
    """:func:`half_widths_m` of a path feature set, float64 (F,)."""
    return half_widths_m(paths.usage, paths.width_m, paths.lanes, paths.is_area)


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


def occluded(candidate: IntArray, hit: IntArray, hit_range_m: FloatArray,
             target_range_m: FloatArray, tol_m: float = OCCLUSION_TOLERANCE_M) -> BoolArray:
    """Whether another footprint (``hit`` != -1, != ``candidate``) comes first on the ray."""
    out: BoolArray = (hit >= 0) & (hit != candidate) & (hit_range_m < target_range_m - tol_m)
    return out


def _reached_first(osm_map: OsmMap, obs: Observations, oi: IntArray, fidx: IntArray,
                   radius: FloatArray, wanted: BoolArray | None = None) -> BoolArray:
    """Whether some camera ray through the detection reaches candidate ``fidx`` first.

    The rays fan across the detection's bearing interval (VISIBILITY_RAYS of them),
    or one ray through the observed point when there is no interval; each runs
    to the observed range plus the search radius. Rays are cast only for the
    observations of the ``wanted`` pairs (default: all); the other pairs get False.
    """
    assert obs.camera_enu is not None
    cast = np.unique(oi if wanted is None else oi[wanted])  # observations that need rays
    cam = obs.camera_enu[cast]
    ray = obs.point_enu[cast] - cam
    reach = np.hypot(ray[:, 0], ray[:, 1]) + radius[cast] + OCCLUSION_TOLERANCE_M
    if obs.az_min_rad is not None and obs.az_max_rad is not None:
        frac = np.linspace(0.0, 1.0, VISIBILITY_RAYS)
        lo = obs.az_min_rad[cast] - VISIBILITY_MARGIN_RAD
        az = lo[:, None] + (obs.az_max_rad[cast] + VISIBILITY_MARGIN_RAD - lo)[:, None] * frac
    else:
        az = np.arctan2(ray[:, 1], ray[:, 0])[:, None]
    k = az.shape[1]
    origins, azimuth, far = np.repeat(cam, k, axis=0), az.reshape(-1), np.repeat(reach, k)
    # Cast short first: most rays meet a facade within RAY_CASCADE_M, and a long ray
    # costs more (its box overlaps more edges); only rays that met nothing go on.
    # The first hit is the same as one long cast.
    hit, _ = osm_map.first_hit("building", origins, azimuth, np.minimum(far, RAY_CASCADE_M))
    again = (hit < 0) & (far > RAY_CASCADE_M)
    if again.any():
        hit[again] = osm_map.first_hit("building", origins[again], azimuth[again],
                                       far[again])[0]
    hits = np.full((len(obs), k), -1, dtype=np.int64)
    hits[cast] = hit.reshape(len(cast), k)
    out: BoolArray = np.any(hits[oi] == fidx[:, None], axis=1)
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
            f_min, f_max = osm_map.angular_extent(kind, fidx, cam)
            miss = ~bearing_overlap(obs.az_min_rad[oi], obs.az_max_rad[oi], f_min, f_max)
        # a candidate already missed by the bearing test needs no ray
        seen = _reached_first(osm_map, obs, oi, fidx, radius, None if miss is None else ~miss)
        # A candidate inside the bearing interval that no ray reaches first is hidden
        # behind another footprint (one outside it is already penalised as a miss).
        occ = ~seen if miss is None else (~seen & ~miss)
    return CandidateRows(oi.astype(np.int64), feats.keys[fidx],
                         cands.distance_m.astype(np.float64),
                         cands.offset_enu.astype(np.float64), half, occ, miss)


def associate(osm_map: OsmMap, kind: Literal["building", "path"],
              beliefs: Sequence[TrackBelief], obs: Observations,
              config: AssociationConfig) -> list[TrackBelief]:
    """Query candidates for ``obs`` and update the tracks' beliefs (one per track)."""
    return update_beliefs(beliefs, obs, candidate_rows(osm_map, kind, obs, config), config)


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
    if not config.own_path:
        return belief
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    obs = Observations.build(np.zeros(len(t), np.int64), t, robot_enu, cov_enu)
    return associate(osm_map, "path", [belief], obs, config)[0]
