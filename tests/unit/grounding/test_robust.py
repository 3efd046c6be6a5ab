"""Robust smoothing: bled stereo depths along the ray are left out of the RTS smoother."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_kalman import reference_filter_smoother

from pgg.errors import InvalidInput
from pgg.grounding import KalmanConfig, smooth_track
from pgg.grounding.robust import (
    MAX_RESIDUAL_SIGMAS,
    coherent,
    lower_quartile,
    robust_inliers,
    running_median,
    running_medians,
    running_modes,
)
from pgg.grounding.smoother import Prior

PLAIN = KalmanConfig(outlier_k=None)


def bled_walker(seed: int, bled_first: int = 0, frac: float = 0.25, n: int = 120,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A 5 km/h walker 20 m from a camera at the origin, seen at 20 Hz for 6 s, 0.1 m noise;
    a fraction of depths (and the first ``bled_first``) bled: the point moves along its
    ray to 0.3-0.8 of its range, as a mask bleeding onto a nearer occluder does.

    Returns t (n,), z (n, 2), R (n, 2, 2) and the bled mask (n,).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.05
    truth = np.column_stack([-7.0 + 5.0 / 3.6 * t, np.full(n, 20.0)])
    z = truth + rng.normal(scale=0.1, size=(n, 2))
    bled = rng.random(n) < frac
    bled[:bled_first] = True
    z[bled] *= rng.uniform(0.3, 0.8, (int(bled.sum()), 1))  # along the ray from the origin
    R = np.tile(np.eye(2) * 0.1**2, (n, 1, 1))
    return t, z, R, bled


def test_running_median_by_hand() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 5.0])
    z = np.column_stack([[0.0, 10.0, 1.0, 2.0, 3.0, 50.0], np.zeros(6)])
    med = running_median(t, z, 0.15)
    # every window holds under 5 samples, so each takes 5 by index, centred and
    # clipped at the ends: k = 0..2 -> samples 0..4 (0, 10, 1, 2, 3): median 2;
    # k = 3..5 -> samples 1..5 (10, 1, 2, 3, 50): median 3
    assert med[:, 0].tolist() == [2.0, 2.0, 2.0, 3.0, 3.0, 3.0]
    wide = running_median(t, z, 10.0)
    assert wide[:, 0].tolist() == [2.5] * 6  # all six


def test_rejection_radius_by_hand() -> None:
    """Distances 1, 1, 0, 3.9, 4.0: lower quartile 1 (the 2nd of 5) -> sigma =
    1 / sqrt(-2 ln 0.75) = 1.3182 m -> radius 3 sigma = 3.9547 m: 3.9 stays, 4.0 goes."""
    t = np.arange(5) * 0.05
    z = np.zeros((5, 2))
    z[:, 1] = [1.0, -1.0, 0.0, 3.9, -4.0]
    cfg = KalmanConfig(outlier_passes=0, outlier_window_s=1.0)
    # a window of five is its own cluster (running_modes: the running median); the
    # median of the five (1, -1, 0, 3.9, -4) is 0: distances are |z|
    assert robust_inliers(t, z, config=cfg).tolist() == [True] * 4 + [False]
    floor = KalmanConfig(outlier_passes=0, outlier_window_s=1.0, outlier_floor_m=4.5)
    assert robust_inliers(t, z, config=floor).all()


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("bled_first", [0, 2])
def test_bled_depths_are_found_and_the_speed_recovered(seed: int, bled_first: int) -> None:
    """A quarter of the depths bled, or the track's first two (where an online gate has
    no reference yet); the running median holds while fewer than half of a window's
    samples are bled."""
    t, z, R, bled = bled_walker(seed, bled_first)
    use = robust_inliers(t, z, R)
    assert not (use & bled).any()  # every bled point is out
    assert (~use & ~bled).sum() <= 2  # and hardly an inlier
    sm = smooth_track(t, z, R)
    assert sm.inliers.tolist() == use.tolist()
    # the same as the textbook smoother on the true inliers alone (independent code)
    _, _, xsm, _ = reference_filter_smoother(t[use], z[use], R[use], 1.0, 4.0)
    np.testing.assert_allclose(sm.x, xsm, rtol=1e-8, atol=1e-8)
    np.testing.assert_array_equal(sm.t_s, t[use])
    assert abs(sm.mean_speed_kmh - 5.0) < 0.3
    plain = smooth_track(t, z, R, PLAIN)
    assert abs(plain.mean_speed_kmh - 5.0) > 0.9  # what the bled depths did before
    assert plain.inliers.all() and len(plain.t_s) == len(t)


def test_running_modes_by_hand() -> None:
    """Twelve samples 0.04 s apart: every +-0.5 s window holds all twelve, so the
    cluster is k = max(ceil(12 / 4), 5) = 5 samples."""
    t = np.arange(12) * 0.04
    # seven of twelve scattered along x (bled), five within 0.2 m of 0: the running
    # median is (5 + 8) / 2 = 6.5 m, among the bled points. The 5th-nearest
    # distances (self included) are 0.2 at x = 0, 0.3 at +-0.1 and >= 0.4 at +-0.2,
    # >= 5 elsewhere: x = 0 is the densest, its cluster {-0.2 .. 0.2} has median 0
    x = [0.0, 5.0, 0.1, 8.0, 11.0, -0.1, 14.0, 17.0, 0.2, 20.0, 23.0, -0.2]
    z = np.column_stack([x, np.zeros(12)])
    assert running_median(t, z, 0.5)[:, 0].tolist() == [6.5] * 12
    assert running_modes(t, z, 0.5).tolist() == [[0.0, 0.0]] * 12
    # five samples (0, 5, 0.1, 8, 11): a window of 5 is its own cluster, the
    # running median's 5
    assert running_modes(t[:5], z[:5], 0.5)[:, 0].tolist() == [5.0] * 5
    # in metres the five bled points at 8-9 m (sigma 0.1 m: nearer, sharper stereo)
    # are tighter (5th nearest 0.5 m from 8.5) than the person's at -1 .. 1 (1 m
    # from 0); in their noise (sigma 1 m) the person's are: squared Mahalanobis
    # 1^2 / (1 + 1) = 0.5 from 0 against 0.5^2 / 0.02 = 12.5 from 8.5
    x = [0.0, 8.0, 0.5, 8.25, 12.0, -0.5, 8.5, 16.0, 1.0, 8.75, 9.0, -1.0]
    z = np.column_stack([x, np.zeros(12)])
    var = np.where(np.isin(x, [8.0, 8.25, 8.5, 8.75, 9.0]), 0.01, 1.0)
    R = var[:, None, None] * np.eye(2)
    assert running_median(t, z, 0.5)[:, 0].tolist() == [8.125] * 12
    assert running_modes(t, z, 0.5)[:, 0].tolist() == [8.5] * 12
    assert running_modes(t, z, 0.5, R)[:, 0].tolist() == [0.0] * 12


def _modes_by_loop(t: np.ndarray, z: np.ndarray, half: float,
                   R: np.ndarray | None) -> np.ndarray:
    """:func:`running_modes` by its definition, one window at a time (np.median,
    np.linalg.inv)."""
    n = len(t)
    out = running_median(t, z, half).copy()
    radius, centre = np.full(n, np.inf), np.zeros((n, 2))
    windows = [np.flatnonzero((t >= t[i] - half) & (t <= t[i] + half)) for i in range(n)]
    for j, w in enumerate(windows):
        if len(w) <= 5:
            continue
        k = max(math.ceil(len(w) / 4), 5)
        d = z[w] - z[j]
        if R is None:
            dist = np.linalg.norm(d, axis=1)
        else:
            dist = np.sqrt(np.einsum("wi,wij,wj->w", d, np.linalg.inv(R[w] + R[j]), d))
        near = np.argsort(dist, kind="stable")[:k]
        radius[j], centre[j] = dist[near[-1]], np.median(z[w][near], axis=0)
    for i, w in enumerate(windows):
        if len(w) > 5:
            out[i] = centre[w[np.argmin(radius[w])]]
    return out


@pytest.mark.parametrize("seed", range(20))
def test_running_modes_equal_a_loop_over_the_windows(seed: int) -> None:
    """Sparse and dense tracks (1-60 Hz), Euclidean (every third rounded to whole
    metres: ties) and under random correlated covariances."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 150))
    t = np.cumsum(rng.uniform(0.015, 0.05 if seed % 2 else 0.4, n))
    z = rng.normal(scale=rng.uniform(0.3, 10.0), size=(n, 2))
    if seed % 3 == 0:
        z = np.round(z)
    np.testing.assert_array_equal(running_modes(t, z, 0.5), _modes_by_loop(t, z, 0.5, None))
    a = rng.normal(size=(n, 2, 2)) * rng.uniform(0.05, 2.0)
    R = a @ a.transpose(0, 2, 1) + 0.01 * np.eye(2)
    np.testing.assert_allclose(running_modes(t, z, 0.5, R), _modes_by_loop(t, z, 0.5, R),
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_with_most_depths_bled_the_walker_is_still_found(seed: int) -> None:
    """60 % of the depths bled (the simulator's bench held a window with 39 of a
    person's 60): the running median lies among the bled points in most windows
    (measured 61-100 %), the densest quarter on the walker (within 1.4 m, a second's
    walk, in 88-100 %), and the smoother finds the walker's 5 km/h (measured: no bled
    point kept, at most 4 of the person's left out, 0.08 km/h off; the median as the
    first reference kept 22-78 bled points and gave 6.5-20 km/h)."""
    t, z, R, bled = bled_walker(seed, frac=0.6)
    truth = np.column_stack([-7.0 + 5.0 / 3.6 * t, np.full(len(t), 20.0)])
    assert (np.hypot(*(running_median(t, z, 0.5) - truth).T) > 1.0).mean() > 0.5
    assert (np.hypot(*(running_modes(t, z, 0.5, R) - truth).T) <= 1.4).mean() > 0.85
    use = robust_inliers(t, z, R)
    assert (use & bled).sum() <= 1
    assert (~use & ~bled).sum() <= 6
    assert abs(smooth_track(t, z, R).mean_speed_kmh - 5.0) < 0.2


@pytest.mark.parametrize("seed", range(40))
def test_a_consistent_walker_is_smoothed_whole(seed: int) -> None:
    """Without bled depths the densest quarter leaves every observation in: the
    robust smoothing is the plain smoother's, to the bit."""
    t, z, R, _ = bled_walker(seed, frac=0.0)
    sm, plain = smooth_track(t, z, R), smooth_track(t, z, R, PLAIN)
    assert sm.inliers.all()
    np.testing.assert_array_equal(sm.speed_kmh, plain.speed_kmh)


def test_clean_or_short_tracks_lose_nothing() -> None:
    t, z, R, _ = bled_walker(7, frac=0.0)
    assert robust_inliers(t, z, R).all()
    assert robust_inliers(t[:4], z[:4] * [[1], [0.3], [1], [1]], R[:4]).all()  # < 5: all
    assert robust_inliers(t, z, R, PLAIN).all()


def test_robust_config_validated() -> None:
    for bad in ({"outlier_k": 0.0}, {"outlier_k": math.inf}, {"outlier_floor_m": -1.0},
                {"outlier_window_s": 0.0}, {"outlier_passes": -1}):
        with pytest.raises(InvalidInput):
            KalmanConfig(**bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", range(20))
def test_running_median_equals_nanmedian_of_the_windows(seed: int) -> None:
    """The sort-based running median against numpy's nanmedian of the same windows,
    with and without each window's own point (ties included: every third track is
    rounded to whole metres)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 150))
    t = np.cumsum(rng.uniform(0.01, 0.4, n))
    z = rng.normal(scale=10.0, size=(n, 2))
    if seed % 3 == 0:
        z = np.round(z)
    half = float(rng.uniform(0.05, 2.0))
    k = np.arange(n)
    lo = np.minimum(np.searchsorted(t, t - half, "left"), np.clip(k - 2, 0, max(n - 5, 0)))
    hi = np.maximum(np.searchsorted(t, t + half, "right"), np.minimum(lo + 5, n))
    expected = np.array([np.nanmedian(z[a:b], axis=0) for a, b in zip(lo, hi, strict=True)])
    np.testing.assert_array_equal(running_median(t, z, half), expected)
    with_point, without = running_medians(t, z, half)
    np.testing.assert_array_equal(with_point, expected)
    if n >= 2:  # the same windows without their own point
        left_out = np.array([np.nanmedian(np.delete(z[a:b], i - a, axis=0), axis=0)
                             for i, (a, b) in enumerate(zip(lo, hi, strict=True))])
        np.testing.assert_array_equal(without, left_out)


@pytest.mark.parametrize("seed", range(3))
def test_every_robust_pass_starts_from_the_prior(seed: int) -> None:
    """The second half of a bled walk, smoothed from the first half's filtered state
    (after its last inlier): the bled depths are still found, and the inliers'
    smoothing is the textbook smoother's over both halves' inliers (each pass, the
    one kept included, started from the prior, not from the first observation)."""
    t, z, R, bled = bled_walker(seed, n=160)
    first = smooth_track(t[:80], z[:80], R[:80])  # robust: the prior is the last inlier's
    assert not (first.inliers & bled[:80]).any()
    part = smooth_track(t[80:], z[80:], R[80:], prior=first.prior_at(-1))
    use = part.inliers
    assert not (use & bled[80:]).any() and (~use & ~bled[80:]).sum() <= 2
    keep = np.concatenate([first.inliers, use])
    _, _, xsm, _ = reference_filter_smoother(t[keep], z[keep], R[keep], 1.0, 4.0)
    np.testing.assert_allclose(part.x, xsm[len(first.t_s):], rtol=1e-8, atol=1e-8)
    assert abs(part.mean_speed_kmh - 5.0) < 0.3


@pytest.mark.parametrize(("prior", "why"), [
    ((1.0, np.zeros(3), np.eye(4)), "expected x"),
    ((1.0, np.zeros(4), np.eye(4)), "not before"),
    ((-1.0, np.array([0.0, math.nan, 0.0, 0.0]), np.eye(4)), "finite"),
    ((-1.0, np.zeros(4), np.diag([1.0, 1.0, 0.0, 1.0])), "positive definite"),
    ((-1.0, np.zeros(4), np.eye(4) + np.triu(np.ones((4, 4)), 1) * 0.1), "symmetric"),
])
def test_bad_priors_name_the_prior(prior: tuple[float, np.ndarray, np.ndarray], why: str,
                                   ) -> None:
    t, z, R, _ = bled_walker(0, n=20)  # t from 0.0
    with pytest.raises(InvalidInput, match=why) as info:
        smooth_track(t, z, R, prior=Prior(*prior))
    assert info.value.field == "prior"


@pytest.mark.parametrize("seed", range(10))
def test_lower_quartile_is_numpys_to_the_bit(seed: int) -> None:
    """The partition-based quartile against np.quantile (its 'linear' method), ties
    included (every other set rounded to decimetres), 1-300 values."""
    rng = np.random.default_rng(seed)
    for _ in range(200):
        d = np.abs(rng.normal(size=int(rng.integers(1, 300)))) * rng.uniform(0.01, 10.0)
        if seed % 2:
            d = np.round(d, 1)
        assert lower_quartile(d) == float(np.quantile(d, 0.25))


def test_coherent_by_hand() -> None:
    """The quartile against MAX_RESIDUAL_SIGMAS times sqrt(median(trace(R) / 2))."""
    R = np.stack([np.diag([4.0, 0.0]), np.diag([1.0, 1.0]), np.diag([0.5, 0.5])])
    sigma = 1.0  # trace / 2: 2, 1, 0.5 -> median 1
    assert MAX_RESIDUAL_SIGMAS == 2.0
    assert coherent(2.0 * sigma, R)
    assert not coherent(2.0 * sigma + 1e-9, R)
    assert coherent(math.nan, R)  # no scale decided (under 5 observations): no verdict
    assert not coherent(0.3, np.tile(np.eye(2) * 0.01, (3, 1, 1)))  # 0.3 m > 2 x 0.1 m


def test_one_object_under_its_noise_is_coherent() -> None:
    """Walkers observed with exactly their stated noise (position sigma 0.2-2 m, no
    bleed), 5-60 observations at 20 Hz: the check withholds almost none (the bound
    is e^-2 per observation beyond 2 sigma, under 0.2 % of tracks of 5)."""
    rng = np.random.default_rng(5)
    verdicts = []
    for _ in range(400):
        n = int(rng.integers(5, 61))
        t = np.arange(n) * 0.05
        v = rng.uniform(0.8, 1.7) * np.array([math.cos(a := rng.uniform(0, 6.3)), math.sin(a)])
        sigma = rng.uniform(0.2, 2.0)
        z = t[:, None] * v + rng.normal(scale=sigma, size=(n, 2))
        R = np.tile(np.eye(2) * sigma**2, (n, 1, 1))
        sm = smooth_track(t, z, R)
        verdicts.append(coherent(sm.residual_quartile_m, R))
    assert sum(verdicts) >= 0.995 * len(verdicts)


def test_a_false_detection_whose_depth_jumps_along_its_ray_is_not_coherent() -> None:
    """A false person box 40 m off whose depth is drawn anew each frame (3-80 m, as the
    simulator's false positives and a segmenter that finds no surface give): the
    robust smoother keeps it whole and its speed is absurd; the check says so."""
    rng = np.random.default_rng(17)
    n = 21
    t = np.arange(n) * 0.05
    ray = np.array([math.cos(0.4), math.sin(0.4)])
    z = rng.uniform(3.0, 80.0, n)[:, None] * ray + rng.normal(scale=0.2, size=(n, 2))
    R = np.tile(np.eye(2) * 1.6**2, (n, 1, 1))  # what stereo + pose give a point at 40 m
    sm = smooth_track(t, z, R)
    assert sm.mean_speed_kmh > 30.0  # no person walks this
    assert not coherent(sm.residual_quartile_m, R)
