"""Facts of grounded tracks: each window's, and the recording's final person speeds.

:func:`facts_for` turns a window's touched tracks (the association beliefs of
buildings and paths, the person tracks' speeds) into :class:`pgg.schemas.Fact` s
with each object's distance and bearing from the robot; :func:`finalize` gives
the RTS-smoothed speeds of a recording's persons at its end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Literal, TypedDict

import numpy as np
import numpy.typing as npt

from pgg.grounding.association import summarize
from pgg.grounding.belief import TrackBelief
from pgg.grounding.kalman import speed_kmh
from pgg.grounding.persons import PersonTrack, latest_person_tracks, person_speeds
from pgg.grounding.recording import GroundingConfig, RecordingState
from pgg.osm.features import key_to_id
from pgg.osm.map import OsmMap
from pgg.schemas import CandidateEvidence, Fact

FloatArray = npt.NDArray[np.float64]
EVIDENCE_TOP = 3


def distance_bearing(point: FloatArray, robot: FloatArray, yaw_rad: float) -> tuple[float, float]:
    """Horizontal distance (m) of ENU ``point`` (2,) from ``robot`` (2,), and its bearing
    from the robot's heading ``yaw_rad`` (deg, counter-clockwise positive, (-180, 180])."""
    d = point - robot
    bearing = math.degrees(math.atan2(float(d[1]), float(d[0])) - yaw_rad)
    bearing = (bearing + 180.0) % 360.0 - 180.0
    return float(np.hypot(d[0], d[1])), 180.0 if bearing == -180.0 else bearing


def _association_fact(osm_map: OsmMap, kind: Literal["building", "path"], name: str,
                      belief: TrackBelief, where: tuple[float, float] | None,
                      languages: Sequence[str]) -> Fact:
    result = summarize(belief)
    feats = osm_map.features(kind)
    index = feats.index_of_key
    names = feats.names_in(languages)

    def of(values: list[str | None], key: int) -> str | None:
        i = index.get(key)
        return None if i is None else values[i]

    evidence = [CandidateEvidence(osm_id=key_to_id(k), name=of(names, k),
                                  probability=min(1.0, p), address=of(feats.addresses, k))
                for k, p in result.evidence[:EVIDENCE_TOP]]
    fields: dict[str, object] = {
        "kind": kind, "track_id": name.split(":", 1)[1],
        "probability": min(1.0, max(0.0, result.probability)),
        "n_observations": result.n_updates, "evidence": evidence}
    if result.best_key is not None:
        i = index.get(result.best_key)
        fields.update(osm_id=key_to_id(result.best_key), name=of(names, result.best_key),
                      address=of(feats.addresses, result.best_key),
                      usage=None if i is None else feats.usage[i],
                      surface=None if i is None else feats.surface[i])
    return Fact(**fields, **_where_fields(where))  # type: ignore[arg-type]


class _Where(TypedDict, total=False):
    distance_m: float
    bearing_deg: float


def _where_fields(where: tuple[float, float] | None) -> _Where:
    """A fact's distance (m) and bearing (deg) fields, rounded; none when unknown."""
    if where is None:
        return {}
    return {"distance_m": round(where[0], 1), "bearing_deg": round(where[1], 1)}


def facts_for(osm_map: OsmMap, touched: dict[str, str], beliefs: dict[str, TrackBelief],
              persons: dict[str, PersonTrack],
              relative: dict[str, tuple[float, float]] | None = None,
              speeds: Mapping[str, tuple[float, float] | None] | None = None,
              languages: Sequence[str] = (),
              ) -> list[Fact]:
    """Facts of the named tracks (``touched``: state key -> kind), sorted by key.

    ``relative`` gives, per state key, the object's distance (m) and bearing (deg)
    from the robot at the window's end; rounded into the facts where present.
    ``speeds``: per person state key, the window's smoothed speed and its sigma
    (km/h, ``GroundingConfig.person_window_speed``), or None: the track is no one
    object's (:func:`pgg.grounding.robust.coherent`) and its fact has no speed; a
    person not in ``speeds`` gets the online filter's. ``languages``: the OSM
    ``name:<code>`` names preferred over ``name`` (``GroundingConfig.name_languages``).
    """
    facts: list[Fact] = []
    where = relative or {}
    given = speeds or {}
    latest = latest_person_tracks(persons, [n for n, k in touched.items() if k == "person"])
    for name, kind in sorted(touched.items()):
        if kind == "person" and latest[persons[name].pseudonym] != name:
            continue
        if kind in ("building", "path"):
            fact = _association_fact(osm_map, kind, name, beliefs[name],  # type: ignore[arg-type]
                                     where.get(name), languages)
        else:
            track = persons[name]
            value: float | None
            spread: float | None
            if name in given:
                value, spread = given[name] or (None, None)
            else:
                speed, sigma = speed_kmh(track.state.x[None], track.state.P[None])
                value, spread = float(speed[0]), float(sigma[0])
            fact = Fact(kind="person", track_id=track.pseudonym, speed_kmh=value,
                        speed_sigma_kmh=spread, n_observations=track.state.n,
                        **_where_fields(where.get(name)))
        facts.append(fact)
    return facts


def finalize(state: RecordingState, config: GroundingConfig | None = None) -> list[Fact]:
    """RTS-smoothed speeds of every person with at least two observations that are
    one object's (:func:`pgg.grounding.robust.coherent`; a history that is not,
    such as a false detection whose depth jumps along its ray, gives no speed).

    The tracks of one re-identified person (one pseudonym) are smoothed as one
    history, in time order, where they are physically consistent
    (:func:`pgg.grounding.persons.person_segments`); inconsistent ones are
    smoothed apart and the person's speed is the mean over all smoothed samples:
    the folded sums of its
    tracks (:mod:`pgg.grounding.fold`) plus the samples of the kept histories
    after each track's ``counted_until_t_s``. ``n_observations`` counts every
    observation, folded ones included.

    A folded track was smoothed on its own while it was folded; only its kept
    tail is smoothed together with the tracks that continue it. A segment's
    smoothing starts from its first track's prior
    (:attr:`pgg.grounding.fold.Folded.prior`: the filter state where its folds
    stopped); a later track of the segment continues
    the segment's history (its own prior, from before the segment's kept rows, is
    not used).
    """
    cfg = config or GroundingConfig()
    return person_speeds(state.persons.values(), cfg.kalman)
