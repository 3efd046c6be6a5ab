"""Person tracks of a recording: online Kalman updates, folds, window and final speeds.

:func:`update_persons` folds a window's person observations into their tracks
(:class:`PersonTrack`: the online filter's state and the kept history), folds a
long history into sums (:mod:`pgg.grounding.fold`) and, where asked, smooths each
observed track's window speed; :func:`person_speeds` gives a recording's final,
RTS-smoothed speed per person (pseudonym), its tracks joined where they are one
physically consistent history (:func:`person_segments`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import groupby
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from pgg.geo.frames import frame_change
from pgg.grounding.fold import Folded, fold, history_sums, pooled_scale
from pgg.grounding.kalman import (
    KalmanConfig,
    KalmanState,
    gated_filter_run,
    kalman_init,
    kalman_step,
)
from pgg.grounding.robust import SpeedTrack, smooth_track
from pgg.grounding.smoother import Prior
from pgg.schemas import Fact

if TYPE_CHECKING:
    from pgg.grounding.window import GroundingConfig

FloatArray = npt.NDArray[np.float64]


#: Fewest kept observations a track's window speed is smoothed from (the robust
#: smoother decides outliers from 5); fewer: the online filter's speed.
MIN_SMOOTHED_OBSERVATIONS = 5

#: Fewest observations ``person_history_max`` may keep: the robust smoother needs 5
#: to decide outliers, and a fold needs a few more to count anything settled.
MIN_PERSON_HISTORY = 10


@dataclass
class PersonTrack:
    """A person's filter state plus the positions the RTS smoother needs at the end.

    Attributes:
        state: the online Kalman state.
        t_s, z_enu, r_enu: the kept history: times (s), east/north positions (m)
            and their (2, 2) covariances (m^2), in time order.
        pseudonym: the person's name in the recording (``Person_01``).
        folded: the sums of the history folded away (None: nothing folded; the
            kept history is the whole track).
        frame_origin: ``(lat_deg, lon_deg, alt_m)`` of the ENU frame (a map's,
            :attr:`pgg.geo.EnuFrame.origin`) that the positions, velocities and
            covariances are in; None: not known (a track this window made, or a
            record written before frames were kept), taken as the map's. A map
            replaced under an open recording has another frame:
            :func:`in_frame` carries the track over.
        up_m: the up coordinate (m) in that frame of the latest kept observation:
            the height the east/north positions are carried to another frame at
            (a map frame's origin lies on the ellipsoid, so this is about the
            ground's height, hundreds of metres, which the frames' tilt turns into
            centimetres to metres of east/north between origins kilometres apart).
    """

    state: KalmanState
    t_s: list[float] = field(default_factory=list)
    z_enu: list[tuple[float, float]] = field(default_factory=list)
    r_enu: list[FloatArray] = field(default_factory=list)
    pseudonym: str = ""
    folded: Folded | None = None
    frame_origin: tuple[float, float, float] | None = None
    up_m: float = 0.0

    @property
    def n_observations(self) -> int:
        """Every observation of the track, folded ones included."""
        return len(self.t_s) + (0 if self.folded is None else self.folded.n_obs)

    @property
    def counted_until_t_s(self) -> float:
        """Time (s) up to which the folded sums hold the smoothed samples (-inf: none)."""
        return -math.inf if self.folded is None else self.folded.counted_until_t_s

    def first_observation(self) -> tuple[float, tuple[float, float], FloatArray]:
        """``(t_s, z_enu, r_enu (2, 2))`` of the track's first observation (folded or
        kept); the track must have one."""
        f = self.folded
        if f is None:
            return self.t_s[0], self.z_enu[0], np.asarray(self.r_enu[0])
        return f.first_t_s, f.first_z_enu, np.array(f.first_r_enu).reshape(2, 2)


def in_frame(track: PersonTrack, origin: tuple[float, float, float]) -> PersonTrack:
    """``track`` in the ENU frame at ``origin`` (``(lat_deg, lon_deg, alt_m)``).

    A track already there, or of no known frame (taken as that one), is returned as
    it is but for its ``frame_origin``. Otherwise every position, velocity and
    covariance moves by the rigid motion between the two frames
    (:func:`pgg.geo.frame_change`), every point taken at the track's ``up_m`` (its
    latest observation's height in the old frame: a person's points of a window lie
    within metres of one another in height, and the frames tilt by the angle between
    the origins' verticals, 1.6e-4 rad a kilometre, so a metre of height is 1.6 mm
    of east/north 10 km away). Speeds and the spread of the history are kept; their
    frame is the new one.
    """
    if track.frame_origin is None or track.frame_origin == origin:
        return track if track.frame_origin == origin else replace(track, frame_origin=origin)
    m, t = frame_change(track.frame_origin, origin)
    a, b = m[:2, :2], t[:2] + m[:2, 2] * track.up_m
    e_now, n_now = float(track.state.x[0]), float(track.state.x[2])
    up = float(m[2, 0] * e_now + m[2, 1] * n_now + m[2, 2] * track.up_m + t[2])
    # the state [e, ve, n, vn]: positions move, velocities turn
    j = np.zeros((4, 4))
    j[np.ix_([0, 2], [0, 2])] = a
    j[np.ix_([1, 3], [1, 3])] = a
    shift = np.array([b[0], 0.0, b[1], 0.0])
    state = replace(track.state, x=j @ track.state.x + shift, P=j @ track.state.P @ j.T)
    z = np.asarray(track.z_enu, dtype=np.float64).reshape(-1, 2) @ a.T + b
    r = a @ np.asarray(track.r_enu, dtype=np.float64).reshape(-1, 2, 2) @ a.T
    folded = track.folded
    if folded is not None:
        e0, n0 = (a @ np.asarray(folded.first_z_enu) + b).tolist()
        r0 = (a @ np.asarray(folded.first_r_enu).reshape(2, 2) @ a.T).ravel().tolist()
        prior = folded.prior  # None while no sample is counted (all zeros)
        if prior is not None:
            prior = Prior(prior.t_s, j @ prior.x + shift, j @ prior.P @ j.T)
        folded = replace(folded, first_z_enu=(e0, n0),
                         first_r_enu=tuple(r0)).with_prior(prior)
    return replace(track, state=state, z_enu=[(e, n) for e, n in z.tolist()], r_enu=list(r),
                   folded=folded, frame_origin=origin, up_m=up)


def update_persons(rows: Sequence[int], tracks: Sequence[str], t_s: FloatArray,
                   point: FloatArray, cov: FloatArray, persons: dict[str, PersonTrack],
                   pseudonyms: dict[str, str], cfg: GroundingConfig, touched: dict[str, str],
                   skipped: dict[str, int],
                   speeds: dict[str, tuple[float, float] | None]) -> None:
    """Kalman-update person tracks in time order (``rows`` not empty).

    A new track takes its name from ``pseudonyms`` (the gallery's, per state key).
    Observations the innovation gate rejects are counted in
    ``skipped["person_outliers"]`` and leave the online state as it was; the
    history keeps every observation for the robust smoother at the end, up to
    ``cfg.person_history_max`` of them: a track with more folds its settled
    history once the window's observations are in (:func:`pgg.grounding.fold.fold`).
    With ``cfg.person_window_speed`` ``"smoothed"``, each track this window observed
    gets its window speed and sigma (km/h) in ``speeds``, or None where its kept
    history is not one object's (:func:`pgg.grounding.robust.coherent`): no speed.
    ``point`` is (N, 2) east/north or (N, 3) with up, which a track keeps as its
    ``up_m`` (the latest kept observation's).
    """
    seen, first_new = _person_updates(rows, tracks, t_s, point, cov, persons, pseudonyms,
                                      cfg, touched, skipped)
    limit = cfg.person_history_max
    for name in sorted(seen):
        track = persons[name]
        smooth: SpeedTrack | None = None
        if limit is not None and len(track.t_s) > limit:
            folded, k, smooth = fold(track.t_s, track.z_enu, track.r_enu, track.folded,
                                     history_max=limit, lag_s=cfg.person_fold_lag_s,
                                     config=cfg.kalman)
            persons[name] = replace(track, t_s=track.t_s[k:], z_enu=track.z_enu[k:],
                                    r_enu=track.r_enu[k:], folded=folded)
        if (cfg.person_window_speed != "smoothed" or name not in first_new
                or len(track.t_s) < MIN_SMOOTHED_OBSERVATIONS):
            continue
        if smooth is None:
            f = track.folded
            smooth = smooth_track(track.t_s, track.z_enu, np.asarray(track.r_enu), cfg.kalman,
                                  scale=None if f is None else f.scale,
                                  prior=None if f is None else f.prior)
        if not smooth.one_object:
            speeds[name] = None
            continue
        # this window's inlier samples; none (all of them outliers for the smoother,
        # as after a track that jumped to another person): the latest inlier's
        lo = min(int(np.searchsorted(smooth.t_s, first_new[name], side="left")),
                 len(smooth.t_s) - 1)
        speeds[name] = (float(smooth.speed_kmh[lo:].mean()),
                        float(smooth.speed_sigma_kmh[lo:].mean()))


def _person_updates(rows: Sequence[int], tracks: Sequence[str], t_s: FloatArray,
                    point: FloatArray, cov: FloatArray, persons: dict[str, PersonTrack],
                    pseudonyms: dict[str, str], cfg: GroundingConfig,
                    touched: dict[str, str], skipped: dict[str, int],
                    ) -> tuple[list[str], dict[str, float]]:
    """The online part of :func:`update_persons`: each track's observations of the window,
    in time order, folded into its state (:func:`gated_filter_run`) and appended
    to a copy of its history.

    Returns:
        The names of the tracks observed (their entries in ``persons`` are this
        window's copies), and the time (s) of each one's first observation kept,
        for those that kept one.

    Raises:
        InvalidInput: an observation fails :func:`kalman_step`'s checks and is not
            skipped (the earliest such, as when the rows of all tracks were folded
            in one by one in time order).
    """
    # kalman_step's input checks, for all rows at once
    idx = np.asarray(rows, dtype=np.int64)
    r_all = cov[idx, :2, :2]
    ok = (np.isfinite(t_s[idx]) & np.isfinite(point[idx, :2]).all(axis=1)
          & np.isfinite(r_all).all(axis=(1, 2)))
    if ok.any():
        sym = 0.5 * (r_all[ok] + r_all[ok].transpose(0, 2, 1))
        ok[ok] = (np.linalg.eigvalsh(sym) > 0.0).all(axis=1)
    valid = dict(zip(rows, ok.tolist(), strict=True))
    times = t_s.tolist()
    order = sorted(rows, key=times.__getitem__)
    position = {i: k for k, i in enumerate(order)}
    by_track: dict[str, list[int]] = {}
    for i in order:
        by_track.setdefault(f"person:{tracks[i]}", []).append(i)
    rejected = 0
    first_kept: dict[str, int] = {}  # each track's first row the history keeps
    failed: list[tuple[int, KalmanState | None]] = []  # (row, the state before it)
    for name, track_rows in by_track.items():
        track = persons.get(name)
        kept: list[int] = []  # the rows the history keeps
        accepted: set[int] = set()  # those of them the filter folded in
        if track is None:
            first = track_rows[0]
            if not valid[first]:
                failed.append((first, None))
                continue
            track = PersonTrack(kalman_init(times[first], point[first, :2],
                                            cov[first, :2, :2], cfg.kalman),
                                pseudonym=pseudonyms[name])
            kept.append(first)
            accepted.add(first)
            track_rows = track_rows[1:]
        state = track.state
        for is_valid, group in groupby(track_rows, key=valid.__getitem__):
            run_rows = list(group)
            if not is_valid:
                # an invalid row not after the state's time is left out as a second
                # box in one frame is; the first that is after it fails (the track
                # stops there)
                bad = next((i for i in run_rows if not times[i] <= state.t_s), None)
                if bad is not None:
                    failed.append((bad, state))
                    break
                continue
            run = gated_filter_run(state, [times[i] for i in run_rows], point[run_rows, :2],
                                   cov[run_rows, :2, :2], cfg.kalman)
            state = run.state
            # A rejected observation is an outlier (bled depth) for the online state;
            # the history keeps it, as the smoother re-decides from the whole track
            # (a gate that locked onto bled samples early rejects the person's own).
            # A skipped one is a second box of the same track in one frame.
            rejected += len(run.rejected)
            left_out, out = set(run.skipped), set(run.rejected)
            kept += [i for k, i in enumerate(run_rows) if k not in left_out]
            accepted.update(i for k, i in enumerate(run_rows)
                            if k not in left_out and k not in out)
        kept, appended = _increasing(kept, times, track.t_s[-1] if track.t_s else -math.inf,
                                     accepted)
        # the input state's lists are copied, never appended to
        persons[name] = PersonTrack(state, track.t_s + [times[i] for i in kept],
                                    track.z_enu + [(e, n) for e, n in point[kept, :2].tolist()],
                                    track.r_enu + [cov[i, :2, :2] for i in kept],
                                    track.pseudonym, track.folded, track.frame_origin,
                                    float(point[kept[-1], 2]) if kept and point.shape[1] > 2
                                    else track.up_m)
        if appended is not None:
            first_kept[name] = appended
    if failed:
        # tracks are independent, but one by one in time order the error was that
        # of the failed row that came first: its own checks raise it here
        i, before = min(failed, key=lambda f: position[f[0]])
        if before is None:
            kalman_init(times[i], point[i, :2], cov[i, :2, :2], cfg.kalman)
        else:
            kalman_step(before, times[i], point[i, :2], cov[i, :2, :2], cfg.kalman)
        raise AssertionError(f"person row {i} failed the checks that kalman_step passed")
    skipped["person_outliers"] = rejected
    # touched in the order the tracks' first kept rows came
    for name in sorted(first_kept, key=lambda n: position[first_kept[n]]):
        touched[name] = "person"
    return list(by_track), {name: times[i] for name, i in first_kept.items()}


def _increasing(kept: list[int], times: list[float], last_t_s: float,
                accepted: set[int]) -> tuple[list[int], int | None]:
    """The rows of ``kept`` (in time order) that a history ending at ``last_t_s`` keeps:
    its times strictly increasing, one observation a time.

    A rejected observation is kept without moving the filter's time, so a second
    one at its time is not skipped by the filter (a frame both windows were cut at,
    resent; two boxes of the track in one frame after a rejected first). Of
    this window's rows at one time the first the filter folded in stands, else the
    first; a row at the time the history already ends with is left out.

    Returns:
        The rows kept, and the first row appended (None: none), which orders the
        touched tracks even where a later row at its time stands in for it.
    """
    out: list[int] = []
    first: int | None = None
    for i in kept:
        if times[i] > last_t_s:
            out.append(i)
            last_t_s = times[i]
            first = i if first is None else first
        elif (out and times[out[-1]] == times[i] and i in accepted
              and out[-1] not in accepted):
            out[-1] = i
    return out, first


def latest_person_tracks(persons: Mapping[str, PersonTrack], names: Iterable[str],
                         ) -> dict[str, str]:
    """Per pseudonym, the state key of its latest track among ``names`` (the later
    filter time; on a tie the first in sorted order): with two tracks of one
    re-identified person in a window, the later one speaks for it."""
    latest: dict[str, str] = {}
    for name in sorted(names):
        track = persons[name]
        other = latest.get(track.pseudonym)
        if other is None or persons[other].state.t_s < track.state.t_s:
            latest[track.pseudonym] = name
    return latest


#: Fastest a person is taken to move between two sightings (m/s): a run; walkers
#: keep under 2 m/s. Two tracks of one pseudonym farther apart than this allows
#: (plus their position uncertainty) cannot be one history.
MAX_PERSON_SPEED_MPS = 3.0


def person_segments(tracks: Sequence[PersonTrack]) -> list[list[PersonTrack]]:
    """Tracks of one pseudonym as physically consistent histories, in time order.

    The tracks are taken by first time; a track continues the current history
    when it starts after the history's last observation, no farther from it
    than ``MAX_PERSON_SPEED_MPS`` times the gap plus 3 sigma of the two
    positions (their covariances). Otherwise (overlap in time: one person cannot
    be two tracks at once; or a jump no walker makes) it starts a new history:
    re-ID merged two persons, and smoothing them as one would draw a sprint
    between them.
    """
    segments: list[list[PersonTrack]] = []
    firsts = {id(tr): tr.first_observation() for tr in tracks if tr.t_s}
    for track in sorted((tr for tr in tracks if tr.t_s), key=lambda tr: firsts[id(tr)][0]):
        if segments:
            last = segments[-1][-1]
            t0, z0, r0 = firsts[id(track)]
            gap_s = t0 - last.t_s[-1]
            jump = float(np.hypot(*np.subtract(z0, last.z_enu[-1])))
            slack = 3.0 * math.sqrt(float(np.trace(r0) + np.trace(last.r_enu[-1])))
            if gap_s > 0.0 and jump <= MAX_PERSON_SPEED_MPS * gap_s + slack:
                segments[-1].append(track)
                continue
        segments.append([track])
    return segments


def person_speeds(tracks: Iterable[PersonTrack], kalman: KalmanConfig) -> list[Fact]:
    """:func:`pgg.grounding.facts.finalize`'s speeds of ``tracks`` (a recording's
    person tracks), smoothed with ``kalman``."""
    by_person: dict[str, list[PersonTrack]] = {}
    for track in tracks:
        by_person.setdefault(track.pseudonym, []).append(track)
    facts = []
    for pseudonym, theirs in by_person.items():
        speeds: list[FloatArray] = []
        sigmas: list[FloatArray] = []
        folded_speed = folded_sigma = 0.0
        n_samples = n_obs = 0
        for segment in person_segments(theirs):
            folds = [tr.folded for tr in segment if tr.folded is not None]
            rows = [row for track in segment
                    for row in zip(track.t_s, track.z_enu, track.r_enu,
                                   [track.counted_until_t_s] * len(track.t_s), strict=True)]
            prior = None if segment[0].folded is None else segment[0].folded.prior
            if len(rows) < 2 and not folds:
                continue
            for f in folds:
                folded_speed += f.speed_sum_kmh
                folded_sigma += f.sigma_sum_kmh
                n_samples += f.n_samples
            n_obs += sum(tr.n_observations for tr in segment)
            if len(rows) >= (1 if prior is not None else 2):
                kept = history_sums([row[0] for row in rows], [row[1] for row in rows],
                                    [row[2] for row in rows], [row[3] for row in rows],
                                    kalman, pooled_scale(folds), prior)
                if kept.one_object:  # else its samples are no one's speed: left out
                    speeds.append(kept.speed_kmh)
                    sigmas.append(kept.sigma_kmh)
                    n_samples += len(kept.speed_kmh)
        if not n_samples:
            continue
        # With nothing folded the sums are 0.0 and this is the plain mean, to the bit.
        speed_sum = float(np.concatenate(speeds).sum()) if speeds else 0.0
        sigma_sum = float(np.concatenate(sigmas).sum()) if sigmas else 0.0
        facts.append(Fact(kind="person", track_id=pseudonym,
                          speed_kmh=(speed_sum + folded_speed) / n_samples,
                          speed_sigma_kmh=(sigma_sum + folded_sigma) / n_samples,
                          n_observations=n_obs))
    return facts
