"""The written-out CV step against filterpy's functional predict/update.

Q is filterpy's bit for bit; the step equals filterpy's to rounding (relative
1e-12 of the covariance's scale)."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import predict, update

from pgg.grounding.kalman import (
    H,
    KalmanConfig,
    _exceeds,
    predict_update,
    process_noise,
    transition,
)


@pytest.mark.parametrize("dt", [1e-3, 0.05, 0.5, 3.0, np.float64(0.25)])
@pytest.mark.parametrize("accel", [0.3, 1.0, 2.5])
def test_process_noise_equals_filterpy(dt: float, accel: float) -> None:
    expected = Q_discrete_white_noise(dim=2, dt=dt, var=accel ** 2, block_size=2)
    np.testing.assert_array_equal(process_noise(dt, KalmanConfig(accel_sigma_mps2=accel)),
                                  expected)


@pytest.mark.parametrize("seed", range(20))
def test_predict_update_equals_filterpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg = KalmanConfig(accel_sigma_mps2=float(rng.uniform(0.2, 3.0)))
    a = rng.normal(size=(4, 4))
    P = a @ a.T + 0.1 * np.eye(4)
    x = rng.normal(0.0, 10.0, 4)
    b = rng.normal(size=(2, 2))
    R = b @ b.T + 0.5 * np.eye(2)
    z = rng.normal(0.0, 10.0, 2)
    dt = float(rng.uniform(0.01, 2.0))
    x_ref, P_ref = predict(x, P, transition(dt), process_noise(dt, cfg))
    x_ref, P_ref = update(x_ref, P_ref, z, R, H)
    x_new, P_new = predict_update(x, P, dt, z, R, cfg)
    scale = float(np.abs(P_ref).max())
    np.testing.assert_allclose(x_new, x_ref, rtol=1e-12, atol=1e-12 * np.abs(x_ref).max())
    np.testing.assert_allclose(P_new, P_ref, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_array_equal(P_new, P_new.T)  # the Joseph form keeps P symmetric


@pytest.mark.parametrize("seed", range(10))
def test_gate_decides_as_the_solve(seed: int) -> None:
    """The gate (inverse product, solve in a band around the threshold) agrees with
    ``y @ np.linalg.solve(S, y) > gate``, also for innovations right at the gate."""
    rng = np.random.default_rng(seed)
    for _ in range(200):
        b = rng.normal(size=(2, 2)) * rng.choice([0.01, 1.0, 30.0])
        S = b @ b.T + rng.uniform(1e-4, 1.0) * np.eye(2)
        y = rng.normal(size=2) * rng.choice([0.1, 1.0, 10.0])
        exact = float(y @ np.linalg.solve(S, y))
        for gate in (exact, np.nextafter(exact, 0.0), np.nextafter(exact, np.inf),
                     exact * (1 + 1e-7), exact * (1 - 1e-7), 13.8):
            s_inv = np.linalg.inv(S)
            chi2 = float(y @ s_inv @ y)
            assert _exceeds(chi2, tuple(S.ravel().tolist()), (float(y[0]), float(y[1])),
                            float(gate)) == (exact > gate)
