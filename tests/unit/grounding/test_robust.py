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
    """Distances 1, 1, 1, 1, 3.9, 4.0: lower quartile 1 -> sigma = 1 / sqrt(-2 ln 0.75)
    = 1.3182 m -> radius 3 sigma = 3.9547 m: 3.9 stays, 4.0 goes."""
    t = np.arange(6) * 0.05
    z = np.zeros((6, 2))
    z[:, 1] = [1.0, -1.0, 1.0, -1.0, 3.9, -4.0]
    cfg = KalmanConfig(outlier_passes=0, outlier_window_s=1.0)
    # the median of the six (1, -1, 1, -1, 3.9, -4) is 0: distances are |z|
    assert robust_inliers(t, z, config=cfg).tolist() == [True] * 5 + [False]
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
