"""Grounding: OSM association filter, Kalman walking speed, track counts.

State in, state out: :class:`TrackBelief` and :class:`KalmanState` are small
serializable records the state store keeps between windows.
"""

from pgg.grounding.association import (
    AssociationResult,
    summarize,
    update_batch,
    update_beliefs,
)
from pgg.grounding.belief import LOG_MIN, BeliefBatch, TrackBelief
from pgg.grounding.candidates import candidate_rows
from pgg.grounding.config import (
    CONFIGS,
    IMPROVEMENTS,
    AssociationConfig,
    config_by_name,
)
from pgg.grounding.counts import DEFAULT_LABELS, TrackCounts, count_tracks
from pgg.grounding.feature_geometry import (
    bearing_overlap,
    half_widths_m,
    occluded,
    path_half_widths_m,
)
from pgg.grounding.kalman import (
    KalmanConfig,
    KalmanState,
    filter_track,
    kalman_init,
    kalman_step,
    speed_kmh,
)
from pgg.grounding.likelihood import log_kernel, log_likelihoods
from pgg.grounding.observations import CandidateRows, Observations
from pgg.grounding.osm_link import associate, own_path_update, own_path_updates
from pgg.grounding.robust import SpeedTrack, smooth_track

__all__ = [
    "CONFIGS",
    "DEFAULT_LABELS",
    "IMPROVEMENTS",
    "LOG_MIN",
    "AssociationConfig",
    "AssociationResult",
    "BeliefBatch",
    "CandidateRows",
    "KalmanConfig",
    "KalmanState",
    "Observations",
    "SpeedTrack",
    "TrackBelief",
    "TrackCounts",
    "associate",
    "bearing_overlap",
    "candidate_rows",
    "config_by_name",
    "count_tracks",
    "filter_track",
    "half_widths_m",
    "kalman_init",
    "kalman_step",
    "log_kernel",
    "log_likelihoods",
    "occluded",
    "own_path_update",
    "own_path_updates",
    "path_half_widths_m",
    "smooth_track",
    "speed_kmh",
    "summarize",
    "update_batch",
    "update_beliefs",
]
