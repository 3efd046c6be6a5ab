"""What window grounding keeps per recording: its configuration, state and results.

:class:`GroundingConfig` parameterizes :func:`pgg.grounding.window.ground_window`;
:class:`RecordingState` is every track's record between windows (what a state
store keeps) and :class:`WindowResult` the facts of one window. The constants
name the tracks and records that a recording's state is keyed by.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from pgg.errors import InvalidInput
from pgg.grounding.belief import TrackBelief
from pgg.grounding.config import AssociationConfig
from pgg.grounding.kalman import KalmanConfig
from pgg.grounding.persons import MIN_PERSON_HISTORY, PersonTrack
from pgg.grounding.reid import Gallery, ReidConfig
from pgg.osm.features import check_name_languages
from pgg.schemas import Fact
from pgg.tracking import ByteTrackConfig, TrackerState

ROBOT_PATH_TRACK = "robot"
"""Track id of the path under the robot (updated from poses, no detection needed)."""
TRACKER_PREFIX = "_tracker:"
"""Record name prefix of a label's ByteTrack state (``"_tracker:person"``)."""
TRACK_PREFIX = "pgg-"
"""Track ids that pgg's tracker assigns (``"pgg-7"``) start with this."""
STATEFUL = ("building", "path", "person")
"""Labels whose tracks keep state between windows (the rest are only counted)."""
GALLERY = "_gallery"
"""Record name of the recording's re-ID gallery (person pseudonyms)."""


@dataclass(frozen=True)
class GroundingConfig:
    """Parameters of window grounding.

    Attributes:
        association: the OSM association filter (paper or default).
        kalman: the speed filter.
        sigma_disp_px: stereo disparity 1-sigma (px) for the depth model.
        sigma_px: detection-centre pixel 1-sigma.
        tracking: ByteTrack for detections that arrive without ``track_id`` (one
            tracker per label, its state kept with the recording); None makes each
            such detection its own one-frame track instead. Frames elapsed are
            counted at ``frame_rate`` (20 Hz, the robots' pose rate).
        reid: re-ID matching of new person tracks against the recording's
            gallery (a person who comes back under a new track id keeps their
            pseudonym when the detections carry embeddings).
        reid_memory_s: an identity unseen for longer than this (s) forgets its
            appearance and is no longer matched; it then leaves the gallery with
            its track bindings (:meth:`pgg.grounding.reid.Gallery.retire`), which
            bounds the gallery on long recordings. Its tracks keep their pseudonyms
            in their person records.
        body_height_m: height (m) of the pose's origin (the body frame) above the
            ground it stands on; the local ground for ``ground_height`` is the
            pose's altitude minus this.
        person_history_max: most raw observations a person track keeps for the
            smoother at the end; beyond it, a window folds the settled part of the
            history into sums and a prior (:mod:`pgg.grounding.fold`), so a
            person's state record stays small (64: at most 356 + 48 + pseudonym +
            56 x 64 bytes, under 4 KB, and 3.5 KB with symmetric covariances, as the
            projection makes them) however long the person is tracked, and the cost
            of a window does not grow with the track's age. None keeps every
            observation: the end smooths each whole track, as the paper does, at
            48 B per observation. Both association models (``paper``,
            ``default``) fold by default: it is a bound on stored state, not part
            of either model, and what it changes in a speed (RMS 0.03 km/h on
            simulated walkers, ``tests/unit/grounding/test_fold.py``) is below
            the speeds' own error.
        person_fold_lag_s: a fold counts the smoothed speeds of samples at least
            this long (s) before the newest observation and drops every observation
            up to there; newer ones wait for more future data. The dropped part
            lives on as the filter state after its last counted sample, which the
            next smoothing starts from, so the lag is the fold's only approximation
            of the whole track's smoothing (without robust inliers, exact to
            rounding for a long lag). 1.5 s, measured on 24 simulated walkers:
            without robust inliers (the lag's effect alone) the folded speed is
            0.022 km/h RMS from whole-track smoothing (1 s: 0.069; 0.5 s: 0.14);
            with them 0.029 (1 s: 0.036; 0.5 s: 0.029), outlier decisions per kept
            history dominating. The kept history is about a lag plus a window of
            observations (27 + 54 at 18 Hz and 3 s windows), which is what a
            window smooths per person; denser tracks shrink the lag to fit
            ``person_history_max``.
        person_window_speed: what a window's person fact gives as the speed.
            ``"smoothed"``: the mean RTS-smoothed speed (robust inliers, as at the
            end) over the track's observations in this window, with its kept
            history and fold prior before them: the same smoothing a fold makes
            anyway (a track that does not fold this window is smoothed once, at
            most ``person_history_max`` observations). ``"filter"``: the online
            filter's latest speed. A track with fewer than
            ``MIN_SMOOTHED_OBSERVATIONS`` kept observations reports the filter's.
        off_map_margin_m: a frame whose robot position lies farther than this
            (m) outside the map's bounds (:meth:`pgg.osm.map.OsmMap.outside`)
            sees nothing the map holds (buildings are detected to ~200 m): its
            building and path detections are not associated and are counted in
            ``skipped['off_map']``, so a robot beyond the map's edge, or a
            service holding another city's map, shows in every result instead of
            as silent unmatched facts. Persons are tracked as anywhere.
        name_languages: the languages whose OSM names (``name:<code>``, such as
            ``name:en``) the facts give, first preference first, where a feature is
            tagged with one; else its ``name``. Empty: ``name`` (the local name).
    """

    association: AssociationConfig = field(default_factory=AssociationConfig.default)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    tracking: ByteTrackConfig | None = field(
        default_factory=lambda: ByteTrackConfig(frame_rate=20.0))
    reid: ReidConfig = field(default_factory=ReidConfig)
    reid_memory_s: float = 600.0
    sigma_disp_px: float = 0.5
    sigma_px: float = 2.0
    body_height_m: float = 0.0
    person_history_max: int | None = 64
    person_fold_lag_s: float = 1.5
    person_window_speed: Literal["smoothed", "filter"] = "smoothed"
    off_map_margin_m: float = 500.0
    name_languages: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "name_languages", check_name_languages(self.name_languages))
        if self.person_window_speed not in ("smoothed", "filter"):
            raise InvalidInput("person_window_speed", "must be 'smoothed' or 'filter', got "
                                                      f"{self.person_window_speed!r}")
        limit = self.person_history_max
        if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int)
                                  or limit < MIN_PERSON_HISTORY):
            raise InvalidInput("person_history_max", f"must be None or an integer >= "
                                                     f"{MIN_PERSON_HISTORY}, got {limit!r}")
        lag = self.person_fold_lag_s
        if not (isinstance(lag, int | float) and math.isfinite(lag) and lag >= 0.0):
            raise InvalidInput("person_fold_lag_s", f"must be a finite number >= 0, "
                                                    f"got {lag!r}")
        margin = self.off_map_margin_m
        if not (isinstance(margin, int | float) and margin >= 0.0):  # inf: never off the map
            raise InvalidInput("off_map_margin_m", f"must be a number >= 0, got {margin!r}")


@dataclass
class RecordingState:
    """What pgg remembers about one recording between windows.

    It may be partial: a state store loads only the tracks a window touches
    (:func:`~pgg.grounding.window_tracking.touched_tracks`) plus the recording's
    counters, so nothing here may depend on tracks that are absent.

    Attributes:
        beliefs: association state per track, keyed ``"<label>:<track_id>"``.
        persons: Kalman state and history per person track, ``"person:<track_id>"``.
        n_persons: persons seen so far in the recording (pseudonyms Person_01...).
        windows_applied: windows folded in so far.
        trackers: ByteTrack state per label, for detections without track ids.
        gallery: the re-ID gallery (None until a window with persons); with it,
            ``n_persons`` is its number of identities.
        t_last_s: time of the last frame applied so far (None before the first
            window); a later window may not start before it.
    """

    beliefs: dict[str, TrackBelief] = field(default_factory=dict)
    persons: dict[str, PersonTrack] = field(default_factory=dict)
    trackers: dict[str, TrackerState] = field(default_factory=dict)
    gallery: Gallery | None = None
    n_persons: int = 0
    windows_applied: int = 0
    t_last_s: float | None = None


@dataclass(frozen=True)
class WindowResult:
    """Facts grounded from one window."""

    window_id: str
    facts: list[Fact]
    counts: dict[str, int]
    skipped: dict[str, int]
