"""The written-out CV step against filterpy's functional predict/update.

Q is filterpy's bit for bit; the step equals filterpy's to rounding (relative
1e-12 of the covariance's scale)."""

from __future__ import annotations

from collections.abc import Callable
from unittest import mock

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import predict, update

from pgg.errors import InvalidInput
from pgg.grounding.kalman import (
    _SYM,
    H,
    KalmanConfig,
    KalmanState,
    _exceeds,
    gated_filter_run,
    gated_predict_update,
    innovation_chi2,
    kalman_init,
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


def list_step(x: np.ndarray, P: np.ndarray, dt_s: float, z: np.ndarray, R: np.ndarray,
              config: KalmanConfig, gate_chi2: float | None,
              ) -> tuple[np.ndarray, np.ndarray] | None:
    """``gated_predict_update`` as it was written before ``gated_filter_run`` shared
    its arithmetic (rows of a list, in place): the bits both must keep."""
    dt = float(dt_s)
    x0, x1, x2, x3 = x.tolist()
    a = P.tolist()
    for row in (0, 2):
        a[row] = [p + dt * v for p, v in zip(a[row], a[row + 1], strict=True)]
    for r in a:
        r[0] += dt * r[1]
        r[2] += dt * r[3]
    var = config.accel_sigma_mps2 ** 2
    q00, q01, q11 = .25 * dt**4 * var, .5 * dt**3 * var, dt**2 * var
    for i in (0, 2):
        a[i][i] += q00
        a[i][i + 1] += q01
        a[i + 1][i] += q01
        a[i + 1][i + 1] += q11
    x0 += dt * x1
    x2 += dt * x3
    (r00, r01), (r10, r11) = R.tolist()
    z0, z1 = z.tolist()
    y0, y1 = z0 - x0, z1 - x2
    s00, s01, s10, s11 = a[0][0] + r00, a[0][2] + r01, a[2][0] + r10, a[2][2] + r11
    det = s00 * s11 - s01 * s10
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
    if gate_chi2 is not None and _exceeds(
            y0 * (i00 * y0 + i01 * y1) + y1 * (i10 * y0 + i11 * y1),
            (s00, s01, s10, s11), (y0, y1), gate_chi2):
        return None
    K = [(r[0] * i00 + r[2] * i10, r[0] * i01 + r[2] * i11) for r in a]
    x_new = np.array([x0 + K[0][0] * y0 + K[0][1] * y1, x1 + K[1][0] * y0 + K[1][1] * y1,
                      x2 + K[2][0] * y0 + K[2][1] * y1, x3 + K[3][0] * y0 + K[3][1] * y1])
    up = [a[i][j] - k0 * a[j][0] - k1 * a[j][2]
          for i, (k0, k1) in enumerate(K) for j in range(i, 4)]
    return x_new, np.array(up)[_SYM]


Step = Callable[[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, KalmanConfig,
                 float | None], tuple[np.ndarray, np.ndarray] | None]


def step_by_step(step: Step, state: KalmanState, t: list[float], z: np.ndarray, R: np.ndarray,
                 config: KalmanConfig) -> tuple[KalmanState, list[int], list[int]]:
    """The online person filter one observation at a time (as ``update_persons`` ran it):
    the final state, the rejected and the skipped observations."""
    rejected, skipped = [], []
    for k, t_k in enumerate(t):
        if t_k <= state.t_s:
            skipped.append(k)
            continue
        gated = state.n >= config.gate_after_n and t_k - state.t_s < config.gate_max_gap_s
        out = step(state.x, state.P, t_k - state.t_s, z[k], R[k], config,
                   config.gate_chi2 if gated else None)
        if out is None:
            rejected.append(k)
        else:
            state = KalmanState(out[0], out[1], t_k, state.n + 1)
    return state, rejected, skipped


def same_bits(a: KalmanState, b: KalmanState) -> bool:
    return (a.x.shape == b.x.shape == (4,) and a.P.shape == b.P.shape == (4, 4)
            and a.x.tobytes() == b.x.tobytes() and a.P.tobytes() == b.P.tobytes()
            and a.t_s == b.t_s and a.n == b.n)


def _spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    b = rng.normal(size=(n, n)) * scale
    return b @ b.T + scale**2 * np.eye(n)


@pytest.mark.parametrize("seed", range(30))
def test_gated_predict_update_keeps_the_list_arithmetics_bits(seed: int) -> None:
    """Also for a covariance and an R that are symmetric only to rounding (a first
    observation's R is copied into P as it is)."""
    rng = np.random.default_rng(seed)
    cfg = KalmanConfig(accel_sigma_mps2=float(rng.uniform(0.2, 3.0)))
    for _ in range(50):
        P = _spd(rng, 4, 1.0) + rng.normal(size=(4, 4)) * rng.choice([0.0, 1e-9])
        R = _spd(rng, 2, 0.7) + rng.normal(size=(2, 2)) * rng.choice([0.0, 1e-9])
        x, z = rng.normal(0.0, 5.0, 4), rng.normal(0.0, 5.0, 2)
        dt = float(rng.uniform(0.01, 2.0))
        for gate in (None, 13.8, 1.0):
            got, want = gated_predict_update(x, P, dt, z, R, cfg, gate), list_step(
                x, P, dt, z, R, cfg, gate)
            assert (got is None) == (want is None)
            if got is not None and want is not None:
                assert got[0].tobytes() == want[0].tobytes()
                assert got[1].tobytes() == want[1].tobytes()
    with pytest.raises(InvalidInput, match="dt_s"):
        gated_predict_update(x, P, 0.0, z, R, cfg, None)


def _person_track(rng: np.random.Generator, n: int,
                  ) -> tuple[list[float], np.ndarray, np.ndarray]:
    """A walker seen at ~20 Hz with second boxes in a frame, gaps past the gate's
    1 s, bled depths (metres off) and covariances symmetric only to rounding."""
    dt = rng.choice([0.0, 0.05, 0.05, 0.05, 0.1, 1.3], size=n,
                    p=[0.1, 0.4, 0.2, 0.15, 0.1, 0.05])
    t = np.cumsum(dt) + 10.0
    v = rng.normal(0.0, 1.0, 2)
    z = 3.0 + t[:, None] * v + rng.normal(0.0, 0.3, (n, 2))
    bled = rng.random(n) < 0.15
    z[bled] -= rng.uniform(2.0, 6.0, (int(bled.sum()), 1)) * v / np.linalg.norm(v)
    R = np.stack([_spd(rng, 2, 0.3) for _ in range(n)])
    R[:, 0, 1] += rng.normal(0.0, 1e-12, n) * (rng.random(n) < 0.3)
    return t.tolist(), z, R


@pytest.mark.parametrize("step", [gated_predict_update, list_step])
@pytest.mark.parametrize("seed", range(20))
def test_filter_run_equals_the_steps(step: Step, seed: int) -> None:
    """x, P, t_s and n to the bit, and the same rejected and skipped observations,
    from a first observation's state, one past the gate's count, and one in the
    future (its window's first boxes come before it)."""
    rng = np.random.default_rng(seed)
    cfg = KalmanConfig(accel_sigma_mps2=float(rng.uniform(0.5, 2.0)))
    t, z, R = _person_track(rng, 120)
    init = kalman_init(t[0], z[0], R[0], cfg)
    starts = [(init, 1), (step_by_step(step, init, t[1:6], z[1:6], R[1:6], cfg)[0], 6),
              (KalmanState(init.x, init.P, t[3], 5), 0)]
    rejected_any = 0
    for start, k in starts:
        want, rejected, skipped = step_by_step(step, start, t[k:], z[k:], R[k:], cfg)
        run = gated_filter_run(start, t[k:], z[k:], R[k:], cfg)
        assert same_bits(run.state, want)
        assert list(run.rejected) == rejected and list(run.skipped) == skipped
        assert run.accepted == want.n - start.n == len(t) - k - len(rejected) - len(skipped)
        rejected_any += len(rejected)
    assert rejected_any > 0  # the gate rejected some: the test sees its semantics


def test_filter_run_of_nothing_kept_is_the_given_state() -> None:
    state = kalman_init(1.0, [0.0, 0.0], [[1.0, 1e-17], [0.0, 1.0]])
    run = gated_filter_run(state, [0.5, 1.0], np.zeros((2, 2)), np.tile(np.eye(2), (2, 1, 1)))
    assert run.state is state and run.accepted == 0
    assert run.skipped == (0, 1) and run.rejected == ()


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_filter_run_decides_near_the_gate_as_the_solve(side: float) -> None:
    """An innovation within the band around the gate (1e-6 relative), where the
    solve decides: rejected just below its chi2, accepted just above, as step by
    step."""
    rng = np.random.default_rng(7)
    R = _person_track(rng, 40)[2]
    t = [10.0 + 0.05 * k for k in range(40)]  # no second boxes, no gaps
    z = 3.0 + np.array(t)[:, None] * np.array([1.0, 0.2]) + rng.normal(0.0, 0.05, (40, 2))
    z[30] += 1.0  # a chi2 well above 1
    base = KalmanConfig(gate_chi2=1e6)
    before = step_by_step(gated_predict_update, kalman_init(t[0], z[0], R[0], base),
                          t[1:30], z[1:30], R[1:30], base)[0]
    chi2 = innovation_chi2(before.x, before.P, t[30] - before.t_s, z[30], R[30], base)
    assert chi2 > 5.0
    cfg = KalmanConfig(gate_chi2=chi2 * (1.0 + side * 5e-7))
    start = kalman_init(t[0], z[0], R[0], cfg)
    with mock.patch("pgg.grounding.kalman._exceeds", wraps=_exceeds) as solve:
        run = gated_filter_run(start, t[1:], z[1:], R[1:], cfg)
    assert solve.call_count >= 1  # the band's re-check ran
    want, rejected, _ = step_by_step(list_step, start, t[1:], z[1:], R[1:], cfg)
    assert same_bits(run.state, want) and list(run.rejected) == rejected
    assert list(run.rejected) == ([29] if side < 0 else [])  # observation 30 is index 29 of the run


@pytest.mark.parametrize(("n_before", "gap_s", "rejected"), [
    (2, 0.5, False),  # fewer than gate_after_n (3) folded in: no reference yet
    (3, 0.5, True),
    (3, 0.75, True),
    (3, 1.0, False),  # gate_max_gap_s after the last accepted one: always accepted
    (3, 1.5, False),
])
def test_filter_run_gates_from_the_count_and_within_the_gap(n_before: int, gap_s: float,
                                                            rejected: bool) -> None:
    """A point 20 m off a standing person, with the gate's edges exactly
    representable (times in 1/4 s)."""
    cfg = KalmanConfig()
    R = np.tile(np.eye(2) * 0.25, (n_before + 1, 1, 1))
    t = [10.0 + 0.25 * k for k in range(n_before)]
    z = np.zeros((n_before + 1, 2))
    z[-1] = [20.0, 0.0]
    t.append(t[-1] + gap_s)
    run = gated_filter_run(kalman_init(t[0], z[0], R[0], cfg), t[1:], z[1:], R[1:], cfg)
    assert run.rejected == ((n_before - 1,) if rejected else ())
    assert run.state.n == n_before + (0 if rejected else 1)
    assert run.state.t_s == (t[-2] if rejected else t[-1])
