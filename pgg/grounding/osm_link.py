"""Glue between :class:`pgg.osm.OsmMap` queries and the association filter.

:func:`associate` subsamples a batch of observations (:func:`stride_sample`),
queries its candidates (:func:`candidate_rows`) and updates the tracks' beliefs;
:func:`own_path_update` runs the "robot path" update from the robot's own
positions. The candidate rows live in :mod:`pgg.grounding.candidates`, the
geometric tests they use in :mod:`pgg.grounding.feature_geometry`, the view and
stride sampling in :mod:`pgg.grounding.strides`; their names are re-exported here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from pgg.grounding.association import update_beliefs
from pgg.grounding.belief import TrackBelief
from pgg.grounding.candidates import candidate_rows
from pgg.grounding.config import AssociationConfig
from pgg.grounding.feature_geometry import (
    MIN_REACH_M,
    OCCLUSION_TOLERANCE_M,
    PASSAGE_PASSES,
    PASSAGE_STEP_M,
    TWO_PI,
    VISIBILITY_MARGIN_RAD,
    VISIBILITY_RAYS,
    WEDGE_SIGMAS,
    bearing_overlap,
    extent_ratios,
    half_widths_m,
    occluded,
    path_half_widths_m,
    path_sizes,
    pose_margin_rad,
    skip_home_walls,
    touching_paths,
    wedge_coverage,
)
from pgg.grounding.observations import Observations
from pgg.grounding.strides import stride_sample, view_rows
from pgg.osm import OsmMap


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


__all__ = [
    "MIN_REACH_M",
    "OCCLUSION_TOLERANCE_M",
    "PASSAGE_PASSES",
    "PASSAGE_STEP_M",
    "TWO_PI",
    "VISIBILITY_MARGIN_RAD",
    "VISIBILITY_RAYS",
    "WEDGE_SIGMAS",
    "associate",
    "bearing_overlap",
    "candidate_rows",
    "extent_ratios",
    "half_widths_m",
    "occluded",
    "own_path_update",
    "own_path_updates",
    "path_half_widths_m",
    "path_sizes",
    "pose_margin_rad",
    "skip_home_walls",
    "stride_sample",
    "touching_paths",
    "view_rows",
    "wedge_coverage",
]
