"""Kalman speed: filterpy-based filter/RTS vs plain numpy equations, and a simulated walker."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pgg.errors import InvalidInput
from pgg.grounding import (
    KalmanConfig,
    KalmanState,
    filter_track,
    kalman_init,
    kalman_step,
    smooth_track,
    speed_kmh,
)

Arrays4 = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def reference_filter_smoother(t: np.ndarray, z: np.ndarray, R: np.ndarray, accel_var: float,
                              v0_var: float) -> Arrays4:
    """Textbook CV Kalman filter + RTS smoother, state [e, ve, n, vn], written from scratch."""
    H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    x = np.array([z[0, 0], 0.0, z[0, 1], 0.0])
    P = np.diag([R[0, 0, 0], v0_var, R[0, 1, 1], v0_var])
    P[0, 2] = P[2, 0] = R[0, 0, 1]
    xs, Ps, xp, Pp, Fs = [x], [P], [], [], []
    for k in range(1, len(t)):
        dt = t[k] - t[k - 1]
        F1 = np.array([[1.0, dt], [0.0, 1.0]])
        Q1 = accel_var * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        F = np.kron(np.eye(2), F1)
        Q = np.kron(np.eye(2), Q1)
        x, P = F @ x, F @ P @ F.T + Q
        xp.append(x)
        Pp.append(P)
        Fs.append(F)
        S = H @ P @ H.T + R[k]
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (z[k] - H @ x)
        P = (np.eye(4) - K @ H) @ P
        xs.append(x)
        Ps.append(P)
    xf, Pf = np.array(xs), np.array(Ps)
    xsm, Psm = xf.copy(), Pf.copy()
    for k in range(len(t) - 2, -1, -1):
        C = Pf[k] @ Fs[k].T @ np.linalg.inv(Pp[k])
        xsm[k] = xf[k] + C @ (xsm[k + 1] - xp[k])
        Psm[k] = Pf[k] + C @ (Psm[k + 1] - Pp[k]) @ C.T
    return xf, Pf, xsm, Psm


def walker(seed: int, speed_kmh_true: float, sigma_m: float, n: int, dt_s: float
           ) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt_s + rng.uniform(0, 0.1 * dt_s, n)  # slightly irregular sampling
    heading = rng.uniform(0, 2 * math.pi)
    v = speed_kmh_true / 3.6 * np.array([math.cos(heading), math.sin(heading)])
    z = t[:, None] * v[None, :] + rng.normal(scale=sigma_m, size=(n, 2))
    return t, z


@pytest.mark.parametrize("with_R", [False, True])
def test_filter_and_smoother_match_reference(with_R: bool) -> None:
    t, z = walker(0, 5.0, 3.0, 40, 0.5)
    rng = np.random.default_rng(1)
    a = rng.normal(size=(40, 2, 2))
    R = a @ a.transpose(0, 2, 1) + np.eye(2) if with_R else np.tile(np.eye(2) * 100.0, (40, 1, 1))
    xs, Ps, _, _ = filter_track(t, z, R if with_R else None)
    xf, Pf, xsm, Psm = reference_filter_smoother(t, z, R, 1.0, 4.0)
    np.testing.assert_allclose(xs, xf, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(Ps, Pf, rtol=1e-8, atol=1e-9)
    # the plain smoother (robust rejection: test_kalman_robust.py)
    sm = smooth_track(t, z, R if with_R else None, KalmanConfig(outlier_k=None))
    np.testing.assert_allclose(sm.x, xsm, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(sm.P, Psm, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(sm.speed_kmh, np.hypot(xsm[:, 1], xsm[:, 3]) * 3.6, rtol=1e-8)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("sigma_m,n,dt_s,tol_kmh", [
    (1.0, 60, 1.0, 0.5),     # stereo at moderate range
    (10.0, 300, 1.0, 1.0),   # the paper's position sigma, a 5-minute walk
])
def test_simulated_walker_at_5_kmh(seed: int, sigma_m: float, n: int, dt_s: float,
                                   tol_kmh: float) -> None:
    t, z = walker(seed, 5.0, sigma_m, n, dt_s)
    R = np.tile(np.eye(2) * sigma_m**2, (n, 1, 1))
    sm = smooth_track(t, z, R)
    assert abs(sm.mean_speed_kmh - 5.0) < tol_kmh
    mid = sm.speed_sigma_kmh[n // 4: 3 * n // 4]
    assert np.all(mid > 0) and np.all(mid < 5.0)


def test_speed_sigma_delta_method_and_zero_velocity() -> None:
    x = np.array([[0.0, 3.0, 0.0, 4.0], [0.0, 0.0, 0.0, 0.0]])
    P = np.tile(np.diag([1.0, 0.04, 1.0, 0.09]), (2, 1, 1))
    speed, sigma = speed_kmh(x, P)
    assert speed == pytest.approx([18.0, 0.0])
    # g = (0.6, 0.8): var = 0.36 * 0.04 + 0.64 * 0.09 = 0.072
    assert sigma[0] == pytest.approx(math.sqrt(0.072) * 3.6)
    assert sigma[1] == pytest.approx(math.sqrt((0.04 + 0.09) / 2) * 3.6)


def test_step_state_in_state_out_equals_batch_and_round_trips() -> None:
    t, z = walker(3, 5.0, 2.0, 10, 1.0)
    state = kalman_init(t[0], z[0])
    for k in range(1, 10):
        state = kalman_step(KalmanState.from_bytes(state.to_bytes()), t[k], z[k])
    xs, Ps, _, _ = filter_track(t, z)
    np.testing.assert_allclose(state.x, xs[-1], rtol=1e-12)
    np.testing.assert_allclose(state.P, Ps[-1], rtol=1e-9)
    assert state.n == 10 and len(state.to_bytes()) == 128
    again = KalmanState.from_dict(state.to_dict())
    np.testing.assert_array_equal(again.x, state.x)


@pytest.mark.parametrize("t,z", [
    ([0.0, 1.0, 1.0], [[0, 0], [1, 1], [2, 2]]),
    ([0.0, 2.0, 1.0], [[0, 0], [1, 1], [2, 2]]),
    ([0.0, math.nan], [[0, 0], [1, 1]]),
    ([0.0, 1.0], [[0, 0], [math.nan, 1]]),
    ([0.0, 1.0], [[0, 0, 0], [1, 1, 1]]),
    ([], np.zeros((0, 2))),
])
def test_bad_tracks_rejected(t: list[float], z: object) -> None:
    with pytest.raises(InvalidInput):
        smooth_track(t, z)  # type: ignore[arg-type]


def test_bad_step_and_config_rejected() -> None:
    state = kalman_init(5.0, [0.0, 0.0])
    with pytest.raises(InvalidInput, match="strictly increasing"):
        kalman_step(state, 4.0, [1.0, 1.0])
    with pytest.raises(InvalidInput):
        kalman_step(state, 6.0, [1.0, 1.0], R=[[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(InvalidInput):
        KalmanConfig(sigma_pos_m=0.0)
    with pytest.raises(InvalidInput):
        KalmanState.from_bytes(b"\x01" * 10)
