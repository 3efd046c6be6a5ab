"""The fast forward filter and RTS smoother against filterpy (an independent implementation).

filterpy's ``KalmanFilter`` (predict/update per step) gives the forward pass and its
``rts_smoother`` the smoothed states and covariances; the fast ones must equal them
to 1e-9 on random tracks with irregular time steps (gaps included) and
non-diagonal, per-observation R.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter, rts_smoother

from pgg.grounding import smoother
from pgg.grounding.kalman import KalmanConfig, filter_track
from pgg.grounding.robust import smooth_track


def _track(seed: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.01, 0.3, n)
    dt[rng.random(n) < 0.05] = rng.uniform(1.0, 5.0)  # a few gaps
    t = 100.0 + np.cumsum(dt)
    v = rng.normal(scale=1.5, size=2)
    z = t[:, None] * v[None, :] + rng.normal(scale=0.5, size=(n, 2))
    a = rng.normal(size=(n, 2, 2)) * rng.uniform(0.05, 1.0, (n, 1, 1))
    R = a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(2)  # correlated, 0.03-1.5 m
    return t, z, R


def _filterpy(t: np.ndarray, z: np.ndarray, R: np.ndarray, accel: float, v0: float,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Forward filter with filterpy's KalmanFilter, then its rts_smoother."""
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    kf.x = np.array([z[0, 0], 0.0, z[0, 1], 0.0])
    kf.P = np.diag([0.0, v0**2, 0.0, v0**2])
    kf.P[np.ix_([0, 2], [0, 2])] = R[0]
    xs, Ps, Fs, Qs = [kf.x.copy()], [kf.P.copy()], [], []
    for k in range(1, len(t)):
        dt = t[k] - t[k - 1]
        F = np.kron(np.eye(2), np.array([[1.0, dt], [0.0, 1.0]]))
        Q = Q_discrete_white_noise(dim=2, dt=dt, var=accel**2, block_size=2)
        kf.predict(F=F, Q=Q)
        kf.update(z[k], R=R[k])
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
        Fs.append(F)
        Qs.append(Q)
    Fs.append(np.eye(4))
    Qs.append(np.zeros((4, 4)))
    xf, Pf = np.array(xs), np.array(Ps)
    xsm, Psm, _, _ = rts_smoother(xf, Pf, np.array(Fs), np.array(Qs))
    return xf, Pf, xsm, Psm


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("n", [2, 7, 150])
@pytest.mark.parametrize(("accel", "v0"), [(1.0, 2.0), (0.3, 0.5)])
def test_forward_and_smoother_equal_filterpy(seed: int, n: int, accel: float,
                                             v0: float) -> None:
    t, z, R = _track(seed, n)
    xf, Pf, xsm, Psm = _filterpy(t, z, R, accel, v0)
    fp = smoother.forward(t, z, R, accel**2, v0**2)
    scale = np.abs(Pf).max()
    np.testing.assert_allclose(fp.x, xf, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fp.P, Pf, rtol=1e-9, atol=1e-9 * scale)
    x, P = smoother.smooth(t, z, R, accel**2, v0**2)
    np.testing.assert_allclose(x, xsm, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P, Psm, rtol=1e-9, atol=1e-9 * np.abs(Psm).max())
    np.testing.assert_array_equal(smoother.smoothed_means(fp), x)


@pytest.mark.parametrize("seed", range(4))
def test_forward_is_filter_track_to_the_bit(seed: int) -> None:
    """The forward pass is kalman_step's arithmetic, in the same order."""
    t, z, R = _track(seed, 80)
    R = 0.5 * (R + R.transpose(0, 2, 1))
    xs, Ps, Fs, Qs = filter_track(t, z, R, KalmanConfig())
    fp = smoother.forward(t, z, R, 1.0, 4.0)
    np.testing.assert_array_equal(fp.x, xs)
    np.testing.assert_array_equal(fp.P, Ps)
    # and smooth_track smooths with it: filterpy's rts_smoother on filter_track
    xsm, Psm, _, _ = rts_smoother(xs, Ps, Fs, Qs)
    sm = smooth_track(t, z, R, KalmanConfig(outlier_k=None))
    np.testing.assert_allclose(sm.x, xsm, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(sm.P, Psm, rtol=1e-9, atol=1e-9 * np.abs(Psm).max())


def test_one_observation_is_its_own_smoothing() -> None:
    t, z, R = _track(0, 1)
    x, P = smoother.smooth(t, z, R, 1.0, 4.0)
    assert x.tolist() == [[z[0, 0], 0.0, z[0, 1], 0.0]]
    np.testing.assert_array_equal(P[0][np.ix_([0, 2], [0, 2])], R[0])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("k", [1, 40, 149])
def test_a_pass_from_a_prior_is_the_whole_tracks_after_it(seed: int, k: int) -> None:
    """Started from filterpy's filtered state at k-1 (predicted to t_k and updated
    there), the pass over observations k.. has filterpy's whole-track filtered and
    smoothed states and covariances from k on: with nothing observed after the
    last, the smoothed state at t_j depends on the earlier data only through the
    filtered state at j-1."""
    t, z, R = _track(seed, 150)
    xf, Pf, xsm, Psm = _filterpy(t, z, R, 1.0, 2.0)
    P0 = 0.5 * (Pf[k - 1] + Pf[k - 1].T)  # filterpy's Joseph form is symmetric to rounding
    prior = smoother.Prior(float(t[k - 1]), xf[k - 1], P0)
    fp = smoother.forward(t[k:], z[k:], R[k:], 1.0, 4.0, prior)
    np.testing.assert_allclose(fp.x, xf[k:], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fp.P, Pf[k:], rtol=1e-9, atol=1e-9 * np.abs(Pf).max())
    x, P = smoother.smooth(t[k:], z[k:], R[k:], 1.0, 4.0, prior)
    np.testing.assert_allclose(x, xsm[k:], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P, Psm[k:], rtol=1e-9, atol=1e-9 * np.abs(Psm).max())


def test_smooth_track_from_its_own_filtered_state_is_the_same_to_the_bit() -> None:
    """The prior is what the fast forward pass itself left at k-1: the same
    operations in the same order, so the suffix's states equal the whole track's."""
    t, z, R = _track(3, 120)
    R = 0.5 * (R + R.transpose(0, 2, 1))
    cfg = KalmanConfig(outlier_k=None)
    whole = smooth_track(t, z, R, cfg)
    part = smooth_track(t[60:], z[60:], R[60:], cfg, prior=whole.prior_at(59))
    for a, b in [(part.x_filtered, whole.x_filtered), (part.P_filtered, whole.P_filtered),
                 (part.x, whole.x), (part.P, whole.P), (part.speed_kmh, whole.speed_kmh)]:
        assert a is not None and b is not None
        np.testing.assert_array_equal(a, b[60:])
