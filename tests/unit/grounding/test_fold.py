"""Folding a person's settled history: bounded records, (almost) the whole track's speed.

Simulated walkers (3-6 km/h, some stopping, 20 Hz with missed frames, 30-120 s,
stereo-like correlated covariances of 0.1-1 m, 20-35 % of depths bled toward
the camera by U(0.3, 0.8), as :mod:`pgg.sim` bleeds them) are fed window by
window (3 s) through the grounding's person update (``update_persons``) and
finalized, once with folding (the default config) and once keeping every
observation (``person_history_max=None``, the paper's whole-track smoothing).
The oracle is the known true speed; folded and unfolded must both meet it, and
folded must stay close to unfolded.

A second oracle is exact: without robust inliers the model is linear-Gaussian,
and a fold's prior (the filtered state where it stopped counting) makes each
later smoothing equal to the whole track's; with a lag of many smoother time
constants the folded speed is then the whole track's to rounding (random
walkers, irregular steps, correlated covariances), and with the default lag the
difference is the lag's alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from pgg.errors import InvalidInput
from pgg.grounding import persons as person_module
from pgg.grounding import robust as robust_module
from pgg.grounding.fold import Folded, fold
from pgg.grounding.kalman import KalmanConfig
from pgg.grounding.persons import PersonTrack, update_persons
from pgg.grounding.robust import SpeedTrack, running_median, smooth_track
from pgg.grounding.window import GroundingConfig, RecordingState, facts_for, finalize
from pgg.state.records import decode_person, encode_person

RATE_HZ = 20.0
WINDOW_S = 3.0
RECORD_BOUND = 4096


@dataclass(frozen=True)
class Walk:
    """One simulated person track: times (T,), measured positions (T, 2), their
    covariances (T, 2, 2), the true speed (km/h) at each time and the bled mask."""

    t_s: np.ndarray
    z: np.ndarray
    R: np.ndarray
    speed_kmh: np.ndarray
    bled: np.ndarray


def _cov(bearing: np.ndarray, along_m: np.ndarray, across_m: np.ndarray) -> np.ndarray:
    """(T, 2, 2) covariance with sigma ``along_m`` along the ray at ``bearing``, ``across_m``
    across it (stereo: depth error along the ray, pixel error across)."""
    c, s = np.cos(bearing), np.sin(bearing)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    d = np.zeros((len(bearing), 2, 2))
    d[:, 0, 0], d[:, 1, 1] = along_m**2, across_m**2
    out: np.ndarray = rot @ d @ rot.transpose(0, 2, 1)
    return out


def walk(seed: int, duration_s: float, *, stops: bool,
         bled_frac: tuple[float, float] = (0.20, 0.35)) -> Walk:
    """A walker at a constant 3-6 km/h (stopping 2-6 s once or twice if ``stops``) seen
    from a robot 6-20 m away; 10 % of frames missed."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    t = t[rng.random(len(t)) >= 0.1]
    v = rng.uniform(3.0, 6.0) / 3.6
    moving = np.ones(len(t), dtype=bool)
    if stops:
        for _ in range(int(rng.integers(1, 3))):
            t0 = rng.uniform(0.1, 0.8) * duration_s
            moving &= ~((t >= t0) & (t < t0 + rng.uniform(2.0, 6.0)))
    # distance walked: the integral of the speed (stops are exact zero-speed spans)
    dt = np.diff(t, prepend=t[0])
    s = np.cumsum(np.where(moving, v, 0.0) * dt)
    heading = rng.uniform(0, 2 * math.pi) + 0.2 * np.sin(t / 20.0)  # a gentle curve
    person = np.column_stack([np.cumsum(np.diff(s, prepend=0.0) * np.cos(heading)),
                              np.cumsum(np.diff(s, prepend=0.0) * np.sin(heading))])
    # the robot keeps 6-20 m from the person, its bearing to them drifting slowly
    dist = rng.uniform(8.0, 16.0) * (1.0 + 0.25 * np.sin(t / 10.0 + rng.uniform(0, 6)))
    angle = rng.uniform(0, 2 * math.pi) + 0.5 * np.sin(t / 15.0)
    robot = person - dist[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    ray = person - robot
    rng_m = np.hypot(ray[:, 0], ray[:, 1])
    bearing = np.arctan2(ray[:, 1], ray[:, 0])
    bled = rng.random(len(t)) < rng.uniform(*bled_frac)
    factor = np.where(bled, rng.uniform(0.3, 0.8, len(t)), 1.0)
    seen_m = rng_m * factor  # what the depth says
    along = np.clip(0.1 + 0.9 * (seen_m / 20.0) ** 2, 0.1, 1.0)
    across = 0.05 + 0.01 * seen_m
    R = _cov(bearing, along, across)
    noise = (rng.normal(size=(len(t), 1)) * along[:, None]
             * np.column_stack([np.cos(bearing), np.sin(bearing)])
             + rng.normal(size=(len(t), 1)) * across[:, None]
             * np.column_stack([-np.sin(bearing), np.cos(bearing)]))
    z = robot + (ray + noise) * factor[:, None]
    return Walk(t, z, R, np.where(moving, v * 3.6, 0.0), bled)


def random_walker(seed: int, duration_s: float) -> Walk:
    """A point whose velocity is a random walk (0.8 m/s^2 white noise), seen every
    20-90 ms (irregular) with a random, correlated 0.07-0.7 m covariance; nothing bled."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.02, 0.09, int(duration_s * 25)))
    t = t[t < duration_s]
    n = len(t)
    dt = np.diff(t, prepend=t[0])
    v = np.cumsum(rng.normal(size=(n, 2)) * 0.8 * np.sqrt(dt)[:, None], axis=0)
    v += rng.normal(size=2)
    p = np.cumsum(v * dt[:, None], axis=0)
    a = rng.normal(size=(n, 2, 2)) * rng.uniform(0.05, 0.5)
    R = a @ a.transpose(0, 2, 1) + 0.005 * np.eye(2)
    z = p + (np.linalg.cholesky(R) @ rng.normal(size=(n, 2, 1)))[:, :, 0]
    return Walk(t, z, R, np.hypot(v[:, 0], v[:, 1]) * 3.6, np.zeros(n, dtype=bool))


def feed(w: Walk, cfg: GroundingConfig, names: np.ndarray | None = None,
         window_speeds: list[tuple[float | None, float]] | None = None,
         ) -> tuple[RecordingState, list[int]]:
    """The walk through ``update_persons`` window by window; the state and the person
    record's size after each window. ``names``: each observation's track id (all
    ``"p"`` if None), every track the pseudonym ``Person_01``. ``window_speeds``
    gets, per window, the speed its fact reports (None: withheld) and the true mean
    speed over the window's observations (km/h)."""
    ids = np.full(len(w.t_s), "p") if names is None else names
    pseudonyms = {f"person:{i}": "Person_01" for i in set(ids.tolist())}
    state = RecordingState()
    sizes = []
    start = 0.0
    while start < w.t_s[-1] + 1e-9:
        rows = np.flatnonzero((w.t_s >= start) & (w.t_s < start + WINDOW_S))
        start += WINDOW_S
        if not len(rows):
            continue
        persons = dict(state.persons)
        touched: dict[str, str] = {}
        skipped: dict[str, int] = {}
        smoothed: dict[str, tuple[float, float] | None] = {}
        update_persons(list(range(len(rows))), ids[rows].tolist(), w.t_s[rows], w.z[rows],
                       w.R[rows], persons, pseudonyms, cfg, touched, skipped, smoothed)
        state = RecordingState(persons=persons)
        name = f"person:{ids[rows[-1]]}"
        if window_speeds is not None:
            # a person's fact needs no map
            (fact,) = facts_for(None, {name: "person"}, {}, persons, None,  # type: ignore[arg-type]
                                smoothed)
            window_speeds.append((fact.speed_kmh, float(w.speed_kmh[rows].mean())))
        sizes.append(len(encode_person(persons[name])))
    return state, sizes


def speeds(w: Walk, cfg: GroundingConfig) -> tuple[float, float, int]:
    """``(folded mean speed, unfolded mean speed, largest folded record)`` (km/h, B)."""
    state, sizes = feed(w, cfg)
    whole, _ = feed(w, GroundingConfig(person_history_max=None))
    (a,), (b,) = finalize(state, cfg), finalize(whole)
    assert a.n_observations == b.n_observations == len(w.t_s)
    assert a.speed_kmh is not None and b.speed_kmh is not None
    return a.speed_kmh, b.speed_kmh, max(sizes)


SEEDS = range(24)


def rms(d: np.ndarray) -> float:
    return math.sqrt(float(np.mean(d ** 2)))


@pytest.fixture(scope="module")
def results() -> list[tuple[float, float, float, int]]:
    """Per walk: folded, unfolded and true mean speed (km/h), largest record (B)."""
    out = []
    for seed in SEEDS:
        w = walk(seed, 30.0 + 90.0 * (seed % 4) / 3, stops=seed % 2 == 1)
        folded, whole, size = speeds(w, GroundingConfig())
        out.append((folded, whole, float(w.speed_kmh.mean()), size))
    return out


def test_folded_speed_meets_the_true_speed_as_whole_track_smoothing_does(
        results: list[tuple[float, float, float, int]]) -> None:
    folded, whole, truth, _ = (np.array(c) for c in zip(*results, strict=True))
    # the oracle: the known true mean speed (measured, 24 walks: whole-track max 0.12,
    # RMS 0.037 km/h; folded max 0.11, RMS 0.035; folded - whole max 0.025, RMS 0.009).
    # With a running median as the first reference (whole-track max 0.22, RMS 0.061;
    # folded max 0.33, RMS 0.079; folded - whole 0.11, 0.029) the max was seed 16,
    # whose last 0.5 s has 6 of 10 depths bled, which moved the median onto them.
    assert np.abs(whole - truth).max() < 0.15 and rms(whole - truth) < 0.05
    assert np.abs(folded - truth).max() < 0.15 and rms(folded - truth) < 0.05
    # and folding moves the speed by less than its error
    assert np.abs(folded - whole).max() < 0.05
    assert rms(folded - whole) < 0.02


def _accepted(w: Walk, cfg: GroundingConfig, monkeypatch: pytest.MonkeyPatch,
              ) -> tuple[np.ndarray, float]:
    """Per observation of ``w`` (bool (T,)): whether the smoothing that counted it
    (a fold's or the end's) took it as an inlier; and the finalized speed (km/h)."""
    accepted: dict[float, bool] = {}

    def recording(t_s: Sequence[float], z_enu: Sequence[tuple[float, float]],
                  r_enu: Sequence[np.ndarray], folded: Folded | None, *, history_max: int,
                  lag_s: float, config: KalmanConfig) -> tuple[Folded, int, SpeedTrack]:
        out = fold(t_s, z_enu, r_enu, folded, history_max=history_max, lag_s=lag_s,
                   config=config)
        since = -math.inf if folded is None else folded.counted_until_t_s
        t = np.asarray(t_s)
        new = (t > since) & (t <= out[0].counted_until_t_s)
        accepted.update(zip(t[new].tolist(), out[2].inliers[new].tolist(), strict=True))
        return out

    monkeypatch.setattr(person_module, "fold", recording)
    state, _ = feed(w, cfg)
    track = state.persons["person:p"]
    f = track.folded
    assert f is not None
    rest = smooth_track(track.t_s, track.z_enu, np.asarray(track.r_enu), cfg.kalman,
                        scale=f.scale, prior=f.prior)
    t = np.asarray(track.t_s)
    new = t > f.counted_until_t_s
    accepted.update(zip(t[new].tolist(), rest.inliers[new].tolist(), strict=True))
    (fact,) = finalize(state, cfg)
    assert fact.speed_kmh is not None
    return np.array([accepted[x] for x in w.t_s.tolist()]), fact.speed_kmh


def test_folds_do_not_learn_their_scale_from_the_bled_depths_they_accepted(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Seed 55 of the walks above (120 s, stops, 758 of 2155 depths bled). The pooled
    robust scale took each fold's last pass's residual quartile: a fold that accepted
    bled depths smoothed through them, which widened its residuals, the pool and
    the next fold's threshold, until the folds accepted 726 bled depths (whole-track
    smoothing 2) and the speed was 0.40 km/h off the whole track's. A smoothing pass
    can no longer widen the threshold past the quartile of the distances from the
    running median without each point, and a fold pools its smallest quartile
    (measured: 15 accepted, 0.10 km/h off; 19 and 0.02 with a running median as the
    first reference, whose first fold, its first 4.5 s with 46 of 108 depths bled,
    was no one object's and counted nothing: here five bled points within 0.3 m are
    tighter there, in their noise, than the person's, and the fold counts 45 samples
    3.6 km/h fast)."""
    w = walk(55, 120.0, stops=True)
    cfg = GroundingConfig()
    accepted, folded = _accepted(w, cfg, monkeypatch)
    whole = smooth_track(w.t_s, w.z, w.R, cfg.kalman)
    assert int((whole.inliers & w.bled).sum()) <= 5
    assert int((accepted & w.bled).sum()) < 0.1 * int(w.bled.sum())
    assert abs(folded - whole.mean_speed_kmh) < 0.15


#: Without robust inliers, every observation is smoothed: a linear-Gaussian model.
LINEAR = KalmanConfig(outlier_k=None)


@pytest.mark.parametrize("seed", range(4))
def test_with_a_long_lag_the_folded_speed_is_the_whole_tracks(seed: int) -> None:
    """The exact oracle: a 15 s lag is ~20 smoother time constants, so nothing a
    fold counts depends on the observations after it; the fold's prior then makes
    every smoothing equal to the whole track's (measured: 2e-13 km/h; 1e-9 at 10 s)."""
    w = random_walker(seed, 100.0)
    cfg = GroundingConfig(kalman=LINEAR, person_history_max=320, person_fold_lag_s=15.0)
    state, _ = feed(w, cfg)
    whole_cfg = GroundingConfig(kalman=LINEAR, person_history_max=None)
    (a,), (b,) = finalize(state, cfg), finalize(feed(w, whole_cfg)[0], whole_cfg)
    track = state.persons["person:p"]
    assert track.folded is not None and track.folded.n_obs > 1000  # several folds
    assert track.t_s[-1] - track.folded.counted_until_t_s >= 15.0  # the lag never shrank
    assert a.n_observations == b.n_observations == len(w.t_s)
    assert a.speed_kmh == pytest.approx(b.speed_kmh, abs=1e-9)
    assert a.speed_sigma_kmh == pytest.approx(b.speed_sigma_kmh, abs=1e-9)


def test_a_segment_starts_from_its_first_tracks_prior() -> None:
    """A folded track continued by a later track of the same pseudonym: the segment
    is smoothed from the first track's prior, so it equals smoothing both tracks
    as one history (the exact oracle again)."""
    w = random_walker(11, 80.0)
    names = np.where(w.t_s < 70.0, "a", "b")  # b: 10 s, never folded
    cfg = GroundingConfig(kalman=LINEAR, person_history_max=320, person_fold_lag_s=15.0)
    state, _ = feed(w, cfg, names)
    assert state.persons["person:a"].folded is not None
    assert state.persons["person:b"].folded is None
    whole_cfg = GroundingConfig(kalman=LINEAR, person_history_max=None)
    (a,), (b,) = finalize(state, cfg), finalize(feed(w, whole_cfg, names)[0], whole_cfg)
    assert a.n_observations == b.n_observations == len(w.t_s)
    assert a.speed_kmh == pytest.approx(b.speed_kmh, abs=1e-9)


def test_with_the_default_lag_the_lag_is_the_only_approximation() -> None:
    """Without robust inliers, what folding changes is the future a counted sample
    had: ``person_fold_lag_s`` (1.5 s). Measured on the 24 walks: folded - whole
    RMS 0.022, max 0.049 km/h (lag 1.0 s: 0.069 and 0.16; 0.5 s: 0.14 and 0.38)."""
    cfg = GroundingConfig(kalman=LINEAR)
    whole_cfg = GroundingConfig(kalman=LINEAR, person_history_max=None)
    diffs = []
    for seed in SEEDS:
        w = walk(seed, 30.0 + 90.0 * (seed % 4) / 3, stops=seed % 2 == 1)
        (a,), (b,) = finalize(feed(w, cfg)[0], cfg), finalize(feed(w, whole_cfg)[0], whole_cfg)
        assert a.speed_kmh is not None and b.speed_kmh is not None
        diffs.append(a.speed_kmh - b.speed_kmh)
    d = np.array(diffs)
    assert np.abs(d).max() < 0.08 and rms(d) < 0.03


def test_record_stays_under_4_kb_for_a_120_s_track() -> None:
    w = walk(99, 120.0, stops=True)
    state, sizes = feed(w, GroundingConfig())
    assert len(w.t_s) > 2000 and len(sizes) == 40
    assert max(sizes) <= RECORD_BOUND
    assert max(sizes[2:]) - min(sizes[2:]) <= 48 * 30  # bounded, not growing
    track = state.persons["person:p"]
    assert track.folded is not None and track.n_observations == len(w.t_s)
    assert len(track.t_s) <= GroundingConfig().person_history_max  # type: ignore[operator]
    back = decode_person(encode_person(track))
    assert back.folded == track.folded
    # the same walk unfolded: ~48 B per observation
    _, sizes_whole = feed(w, GroundingConfig(person_history_max=None))
    assert sizes_whole[-1] > 48 * len(w.t_s)


def test_first_observation_survives_the_fold() -> None:
    w = walk(3, 30.0, stops=False)
    state, _ = feed(w, GroundingConfig())
    t0, z0, r0 = state.persons["person:p"].first_observation()
    assert t0 == w.t_s[0] and z0 == (w.z[0, 0], w.z[0, 1])
    np.testing.assert_array_equal(r0, w.R[0])


def test_every_sample_is_counted_once() -> None:
    """Fold a history by hand: the samples counted by the folds and by the end are
    each counted once, and with the lag covering the kept history nothing is
    counted before the end."""
    w = walk(5, 12.0, stops=False)
    cfg = KalmanConfig()
    t, z, r = w.t_s.tolist(), [tuple(p) for p in w.z.tolist()], list(w.R)
    folded: Folded | None = None
    counted = 0
    while len(t) > 64:
        folded, k, _ = fold(t[:len(t)], z, r, folded, history_max=64, lag_s=1.0, config=cfg)
        assert k >= 1 and len(t) - k <= 64
        assert t[k - 1] <= folded.counted_until_t_s < t[k]  # dropped up to the boundary
        t, z, r = t[k:], z[k:], r[k:]
        assert folded.n_samples >= counted
        counted = folded.n_samples
        assert t[-1] - folded.counted_until_t_s >= 1.0 - 1e-9
        prior = folded.prior
        assert prior is not None and prior.t_s <= folded.counted_until_t_s
        np.testing.assert_array_equal(prior.P, prior.P.T)
    assert folded is not None
    assert folded.n_obs + len(t) == len(w.t_s)
    # the samples after counted_until, smoothed at the end, are the rest
    rest = smooth_track(t, z, np.asarray(r), cfg, prior=folded.prior)
    late = int((rest.t_s > folded.counted_until_t_s).sum())
    whole = smooth_track(w.t_s, w.z, w.R, cfg)
    assert abs(folded.n_samples + late - len(whole.t_s)) <= 0.05 * len(whole.t_s)


def test_dense_tracks_still_keep_at_most_the_bound() -> None:
    """At 100 Hz, the lag (1 s) is 100 observations: the fold keeps 64."""
    n = 300
    t = (np.arange(n) * 0.01).tolist()
    z = [(0.01 * i * 1.4, 0.0) for i in range(n)]
    r = [np.eye(2) * 0.01] * n
    folded, k, _ = fold(t, z, r, None, history_max=64, lag_s=1.0, config=KalmanConfig())
    assert n - k == 64
    assert folded.counted_until_t_s == t[k - 1]
    assert folded.n_obs == k and 0 < folded.n_samples <= k


@pytest.mark.parametrize(("field", "value"), [
    ("person_history_max", 9), ("person_history_max", 0), ("person_history_max", 64.0),
    ("person_history_max", True), ("person_fold_lag_s", -0.1),
    ("person_fold_lag_s", math.nan), ("person_fold_lag_s", math.inf),
    ("person_fold_lag_s", "1"), ("person_window_speed", "kalman"),
    ("person_window_speed", None),
])
def test_bad_fold_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(InvalidInput) as info:
        GroundingConfig(**{field: value})  # type: ignore[arg-type]
    assert info.value.field == field


def test_input_state_is_not_mutated_by_a_fold() -> None:
    w = walk(7, 15.0, stops=False)
    state, _ = feed(w, GroundingConfig())
    before = encode_person(state.persons["person:p"])
    track: PersonTrack = state.persons["person:p"]
    persons = dict(state.persons)
    more = np.arange(60) * 0.05 + w.t_s[-1] + 0.05
    z = np.tile(w.z[-1], (60, 1))
    R = np.tile(w.R[-1], (60, 1, 1))
    update_persons(list(range(60)), ["p"] * 60, more, z, R, persons, {}, GroundingConfig(), {}, {},
             {})
    assert persons["person:p"].folded != track.folded
    assert encode_person(state.persons["person:p"]) == before


def test_window_speeds_are_smoothed_and_nearer_the_truth_than_the_filters() -> None:
    """What each window says a walker's speed is, against the true mean speed over
    the window's observations, for windows of tracks >= 3 s old: the smoothed window
    speed (the default) against the online filter's (person_window_speed="filter")."""
    errors: dict[str, list[float]] = {"smoothed": [], "filter": []}
    withheld = dict.fromkeys(errors, 0)
    for seed in range(12):
        w = walk(100 + seed, 30.0, stops=seed % 2 == 1)
        for mode in errors:
            said: list[tuple[float | None, float]] = []
            feed(w, GroundingConfig(person_window_speed=mode), window_speeds=said)  # type: ignore[arg-type]
            # the first window: < 3 s old
            errors[mode] += [a - b for a, b in said[1:] if a is not None]
            withheld[mode] += sum(a is None for a, _ in said[1:])
    smoothed, filtered = (rms(np.array(errors[m])) for m in ("smoothed", "filter"))
    assert smoothed < 0.6 * filtered
    assert smoothed < 1.0
    # the filter's speed is never withheld; a smoothed one where the kept history
    # is no one object's (coherent): rarely, on these walkers
    assert withheld["filter"] == 0
    assert withheld["smoothed"] <= 0.05 * len(errors["filter"])


def test_a_window_speed_is_the_mean_smoothed_speed_of_its_observations() -> None:
    """Of a track that does not fold yet: smooth_track over its history, averaged over
    the samples of the last window (an inlier-only mean, as finalize takes it)."""
    w = walk(7, 3.4, stops=False)  # two windows, under 64 observations
    said: list[tuple[float, float]] = []
    state, _ = feed(w, GroundingConfig(), window_speeds=said)
    track = state.persons["person:p"]
    assert track.folded is None and len(track.t_s) == len(w.t_s)
    smooth = smooth_track(w.t_s, w.z, w.R, KalmanConfig())
    last = smooth.t_s >= w.t_s[w.t_s >= WINDOW_S][0]
    assert said[-1][0] == pytest.approx(float(smooth.speed_kmh[last].mean()), abs=1e-9)


def bled_last_window(seed: int) -> Walk:
    """A 5 km/h walker 25 m from a camera at the origin, crossing its view for three
    windows at 20 Hz: depth noise 0.5 m along the ray, each point's covariance the
    pose's 1.5 m (what the grounding gives a person there). Every third depth bled in
    the first two windows, two of every three in the last (40 of 60), by U(0.3, 0.8)
    along the ray."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 3 * WINDOW_S, 1.0 / RATE_HZ)
    person = np.column_stack([-5.0 + 5.0 / 3.6 * t, np.full(len(t), 25.0)])
    ray = person / np.hypot(person[:, 0], person[:, 1])[:, None]
    z = person + rng.normal(scale=0.5, size=(len(t), 1)) * ray
    k = np.arange(len(t))
    bled = np.where(t >= 2 * WINDOW_S, k % 3 != 0, k % 3 == 1)
    z[bled] *= rng.uniform(0.3, 0.8, (int(bled.sum()), 1))
    R = np.tile(np.eye(2) * 1.5**2, (len(t), 1, 1))
    return Walk(t, z, R, np.full(len(t), 5.0), bled)


def _median_first(t_s: np.ndarray, z: np.ndarray, half_s: float, R: np.ndarray | None = None,
                  median: np.ndarray | None = None) -> np.ndarray:
    """The first robust reference before :func:`pgg.grounding.robust.running_modes`:
    the running median."""
    return running_median(t_s, z, half_s) if median is None else median


@pytest.mark.parametrize("seed", range(4))
def test_a_window_with_most_depths_bled_reports_the_walkers_speed(
        seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The last window of :func:`bled_last_window`: its fact says the walker's true
    5 km/h (measured 4.92-5.09 over 10 seeds). With the running median as the first
    reference, which 40 bled depths of 60 move onto the bled points, the smoother
    drew a sprint from the walker to them (8.6-17.6 km/h; the bench's worst online
    error, 19.1 km/h for a 5.5 km/h walker, was such a window)."""
    w = bled_last_window(seed)
    said: list[tuple[float | None, float]] = []
    feed(w, GroundingConfig(), window_speeds=said)
    assert len(said) == 3
    speed, truth = said[-1]
    assert truth == 5.0
    assert speed is not None and abs(speed - truth) < 0.3
    monkeypatch.setattr(robust_module, "running_modes", _median_first)
    before: list[tuple[float | None, float]] = []
    feed(w, GroundingConfig(), window_speeds=before)
    assert before[-1][0] is not None and before[-1][0] > 8.0


def test_a_consistent_walkers_window_speeds_stay_on_its_speed() -> None:
    """24 walkers without bled depths, 9 windows each after the first: each window's
    speed against the true mean speed of its observations (measured: RMS 0.22 km/h,
    max 0.79; 0.22 and 0.83 with the running median as the first reference, which
    no bled depth moves here)."""
    errors = []
    for seed in range(24):
        w = walk(100 + seed, 30.0, stops=seed % 2 == 1, bled_frac=(0.0, 0.0))
        said: list[tuple[float | None, float]] = []
        feed(w, GroundingConfig(), window_speeds=said)
        assert all(a is not None for a, _ in said)
        errors += [a - b for a, b in said[1:] if a is not None]
    assert len(errors) == 24 * 9
    assert rms(np.array(errors)) < 0.25
    assert np.abs(errors).max() < 1.0


def test_a_window_of_outliers_reports_the_latest_inliers_speed() -> None:
    """A window whose few observations all lie 30 m off the track (its id jumped to
    someone else) has no inlier of its own: it reports the smoothed speed at the
    track's latest inlier."""
    w = walk(11, 2.9, stops=False)  # one window, no fold
    cfg = GroundingConfig()
    state, _ = feed(w, cfg)
    persons = dict(state.persons)
    t_new = w.t_s[-1] + 0.1 + 0.05 * np.arange(4)
    z_new = np.tile(w.z[-1] + [30.0, 0.0], (4, 1))
    r_new = np.tile(np.eye(2) * 0.04, (4, 1, 1))
    smoothed: dict[str, tuple[float, float]] = {}
    update_persons(list(range(4)), ["p"] * 4, t_new, z_new, r_new, persons,
             {"person:p": "Person_01"}, cfg, {}, {}, smoothed)
    track = persons["person:p"]
    smooth = smooth_track(track.t_s, track.z_enu, np.asarray(track.r_enu), cfg.kalman)
    assert not smooth.inliers[-4:].any()  # the smoother leaves the jump out
    assert smoothed["person:p"] == (pytest.approx(float(smooth.speed_kmh[-1]), abs=1e-9),
                                    pytest.approx(float(smooth.speed_sigma_kmh[-1]), abs=1e-9))
    (fact,) = facts_for(None, {"person:p": "person"}, {}, persons, None,  # type: ignore[arg-type]
                        smoothed)
    assert fact.speed_kmh == smoothed["person:p"][0]


def ghost(seed: int, n: int, bearing_rad: float) -> Walk:
    """A false person box whose depth is drawn anew each frame: ``n`` frames at 20 Hz,
    3-80 m along one ray from the origin, with the covariance stereo and the pose
    give a point at 40 m."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.05
    ray = np.array([math.cos(bearing_rad), math.sin(bearing_rad)])
    z = rng.uniform(3.0, 80.0, n)[:, None] * ray + rng.normal(scale=0.2, size=(n, 2))
    R = np.tile(np.eye(2) * 1.6**2, (n, 1, 1))
    return Walk(t, z, R, np.zeros(n), np.zeros(n, dtype=bool))


def test_a_false_detection_gets_no_speed_in_its_windows_nor_at_the_end() -> None:
    """A ghost for 2 s: its kept history is no one object's (robust.coherent), so
    neither its window facts nor finalize give a speed; a walker keeps its own."""
    said: list[tuple[float | None, float]] = []
    state, _ = feed(ghost(3, 40, 1.1), GroundingConfig(), window_speeds=said)
    assert [s for s, _ in said] == [None]
    assert finalize(state) == []
    # what the smoother makes of it, unchecked: no walker's speed
    track = state.persons["person:p"]
    raw = smooth_track(track.t_s, track.z_enu, np.asarray(track.r_enu), KalmanConfig())
    assert raw.mean_speed_kmh > 20.0
    real = walk(21, 6.0, stops=False)
    said = []
    state, _ = feed(real, GroundingConfig(), window_speeds=said)
    assert all(s is not None for s, _ in said)
    (fact,) = finalize(state)
    assert fact.speed_kmh == pytest.approx(float(real.speed_kmh.mean()), abs=1.0)


def test_a_long_false_detection_folds_but_counts_nothing() -> None:
    """A ghost for 8 s (more than person_history_max observations): its folds
    drop the observations, count no speed and pool no residual scale, so finalize
    still has nothing to say of it."""
    said: list[tuple[float | None, float]] = []
    state, _ = feed(ghost(8, 160, 2.0), GroundingConfig(), window_speeds=said)
    folded = state.persons["person:p"].folded
    assert folded is not None and folded.n_obs > 0
    assert (folded.n_samples, folded.speed_sum_kmh, folded.quartile_weight) == (0, 0.0, 0)
    assert said and all(s is None for s, _ in said)
    assert finalize(state) == []
