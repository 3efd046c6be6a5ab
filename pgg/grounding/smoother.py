"""Fast constant-velocity forward filter and RTS smoother, for checked tracks.

The same model as :mod:`pgg.grounding.kalman` (state ``[e_m, ve_mps, n_m,
vn_mps]``, ``F = I + dt`` per axis, filterpy's discrete white-noise ``Q``, ``H``
picking east and north), for inputs its callers have already checked (strictly
increasing times, finite values, positive-definite ``R``).

Why not filterpy: its ``rts_smoother`` and a per-observation ``kalman_step`` cost
about 50 us a step in numpy 4x4 calls and one 4x4 inverse per step, and person
history is smoothed every window once it is folded (:mod:`pgg.grounding.fold`).
Here the forward pass is the online filter's own loop on Python floats
(:func:`pgg.grounding.kalman.filter_steps`, ungated, recording each step's gain
and innovation terms), so the filtered states equal
:func:`pgg.grounding.kalman.filter_track`'s to the bit for symmetric ``R``. The
backward pass is the modified Bryson-Frazier form of the RTS smoother (Bierman
1977): it runs on the adjoint
``lambda = -P^-1 (x_smooth - x_filtered)`` and needs no 4x4 inverse, only the
filter's gains and inverted 2x2 innovation covariances. Smoothed means need the
vector recursion alone (a few flops a step); smoothed covariances add a 4x4
recursion, asked for only where speeds' sigmas are wanted. The result is the RTS
smoother's: a test checks it against filterpy's ``rts_smoother`` to 1e-9.

A pass may start from a prior instead of the first observation: the filtered
state ``(t_s, x, P)`` of an earlier part of the same track, strictly before the
first observation (:mod:`pgg.grounding.fold` keeps it for the observations it
drops). For this linear-Gaussian model the filtered states are then those of
filtering the whole track (the same operations in the same order), and the
smoothed ones those of smoothing it with nothing observed after the last
observation given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from pgg.grounding.kalman import StepRecord, filter_steps

FloatArray = npt.NDArray[np.float64]

#: Index of each (i, j) of a symmetric 4x4 in its row-major upper triangle.
_SYM = np.array([[0, 1, 2, 3], [1, 4, 5, 6], [2, 5, 7, 8], [3, 6, 8, 9]])
#: Row-major upper triangle of a 4x4, the order of :func:`_forward`'s covariances.
_TRIU = np.triu_indices(4)


class Prior(NamedTuple):
    """A filtered state to start a forward pass from (before its first observation).

    Attributes:
        t_s: its time (s).
        x: (4,) state ``[e_m, ve_mps, n_m, vn_mps]``.
        P: (4, 4) symmetric covariance (m^2, m^2/s, m^2/s^2); only its upper
            triangle is read.
    """

    t_s: float
    x: FloatArray
    P: FloatArray


@dataclass(frozen=True)
class FilterPass:
    """A forward pass over one track, what the backward passes need.

    Attributes:
        t_s: (T,) times (s).
        x: (T, 4) filtered states.
        P: (T, 4, 4) filtered covariances.
        gains, resid, s_inv, dts: per step the gain ``K`` (8, row-major 4x2),
            ``S^-1 y`` (2), ``S^-1`` (00, symmetrized 01, 11) and the time step to
            the step before (step 0: zeros, never read), as Python floats. A pass
            from a prior has one step more than observations: step 0 is the prior.
    """

    t_s: FloatArray
    x: FloatArray
    P: FloatArray
    gains: list[tuple[float, ...]]
    resid: list[tuple[float, float]]
    s_inv: list[tuple[float, float, float]]
    dts: list[float]


def forward(t_s: FloatArray, z: FloatArray, R: FloatArray, accel_var: float,
            init_speed_var: float, prior: Prior | None = None) -> FilterPass:
    """Kalman-filter one checked track.

    Without a prior the filter starts as :func:`pgg.grounding.kalman.kalman_init`
    does: the first position with covariance ``R[0]``, velocity 0 with variance
    ``init_speed_var``. With one it predicts the prior to the first observation
    and updates there, as it does at every later one.

    Args:
        t_s: (T,) strictly increasing times (s), T >= 1.
        z: (T, 2) east/north positions (m).
        R: (T, 2, 2) positive-definite position covariances (m^2).
        accel_var: white-noise acceleration variance (m^2/s^4).
        init_speed_var: prior variance of each velocity component (m^2/s^2).
        prior: the filtered state to start from, its time strictly before
            ``t_s[0]`` (the caller checks it); None: start at the first observation.
    """
    n = len(t_s)
    if prior is None:
        start = None
        dts = [0.0, *np.diff(t_s).tolist()]
    else:
        start = (float(prior.t_s), np.asarray(prior.x, np.float64).tolist(),
                 np.asarray(prior.P, np.float64)[_TRIU].tolist())
        # np.diff's prepend would copy the track to subtract one float more
        dts = [0.0, float(t_s[0]) - start[0], *np.diff(t_s).tolist()]
    xs, ps, gains, resid, s_inv = _forward(t_s.tolist(), z.tolist(), R.tolist(), accel_var,
                                           init_speed_var, start)
    head = 0 if prior is None else 1  # the prior's step is not an observation's
    P = np.array(ps).reshape(n + head, 10)[head:, _SYM]
    return FilterPass(t_s, np.array(xs).reshape(n + head, 4)[head:], P, gains, resid, s_inv,
                      dts)


def smoothed_means(fp: FilterPass) -> FloatArray:
    """RTS-smoothed states (T, 4) of a forward pass."""
    lam = np.array(_adjoint_means(fp.dts, fp.gains, fp.resid)[-len(fp.t_s):]).reshape(-1, 4, 1)
    out: FloatArray = fp.x - np.matmul(fp.P, lam)[:, :, 0]
    return out


def smoothed_covariances(fp: FilterPass) -> FloatArray:
    """RTS-smoothed covariances (T, 4, 4) of a forward pass."""
    Lam = np.array(_adjoint_covariances(fp.dts, fp.gains, fp.s_inv)[-len(fp.t_s):]
                   ).reshape(-1, 10)[:, _SYM]
    out: FloatArray = fp.P - fp.P @ Lam @ fp.P
    return out


def smooth(t_s: FloatArray, z: FloatArray, R: FloatArray, accel_var: float,
           init_speed_var: float, prior: Prior | None = None,
           ) -> tuple[FloatArray, FloatArray]:
    """Filter and RTS-smooth one checked track (arguments as :func:`forward`).

    Returns:
        ``(x (T, 4), P (T, 4, 4))``: smoothed states and covariances.
    """
    fp = forward(t_s, z, R, accel_var, init_speed_var, prior)
    return smoothed_means(fp), smoothed_covariances(fp)


def _forward(t: list[float], z: list[list[float]], R: list[list[list[float]]],
             var: float, v0_var: float,
             start: tuple[float, list[float], list[float]] | None = None,
             ) -> StepRecord:
    """Kalman filter (:func:`pgg.grounding.kalman.filter_steps`, no gate): per step
    the filtered state (4, flat), the upper triangle of its covariance (10, flat),
    and for the backward pass the gain ``K`` (4x2, row-major), ``S^-1 y`` (2) and
    ``S^-1`` (00, symmetrized 01, 11); step 0 has no update (its gain and residual
    are zeros, never read). Step 0 is the first observation, or ``start`` (time,
    state, covariance's upper triangle) when given: then every observation is an
    update, one step each after it."""
    if start is None:
        (z0, z1), ((r00, r01), (_, r11)) = z[0], R[0]
        t0, x, upper = t[0], [z0, 0.0, z1, 0.0], [r00, 0.0, r01, 0.0, v0_var, 0.0, 0.0,
                                                   r11, 0.0, v0_var]
        t, z, R = t[1:], z[1:], R[1:]
    else:
        t0, x, upper = start
    u = upper
    full = [u[0], u[1], u[2], u[3], u[1], u[4], u[5], u[6], u[2], u[5], u[7], u[8],
            u[3], u[6], u[8], u[9]]
    record = StepRecord(list(x), list(upper), [(0.0,) * 8], [(0.0, 0.0)], [(0.0, 0.0, 0.0)])
    filter_steps(list(x), full, t0, 0, t, z, R, var, None, 0, math.inf, record)
    return record


def _adjoint_means(dts: list[float], gains: list[tuple[float, ...]],
                   resid: list[tuple[float, float]]) -> list[tuple[float, ...]]:
    """``lambda_k`` (T, 4) with ``x_smooth_k = x_k - P_k lambda_k``.

    ``lambda_{T-1} = 0``; ``l~_k = lambda_k - H^T (K_k^T lambda_k + S_k^-1 y_k)``,
    ``lambda_{k-1} = F^T l~_k`` (``F`` from step k-1 to k).
    """
    n = len(gains)
    out: list[tuple[float, ...]] = [(0.0, 0.0, 0.0, 0.0)] * n
    l0 = l1 = l2 = l3 = 0.0
    for k in range(n - 1, 0, -1):
        k00, k01, k10, k11, k20, k21, k30, k31 = gains[k]
        u0, u1 = resid[k]
        w0 = k00 * l0 + k10 * l1 + k20 * l2 + k30 * l3 + u0
        w1 = k01 * l0 + k11 * l1 + k21 * l2 + k31 * l3 + u1
        l0 -= w0
        l2 -= w1
        dt = dts[k]
        l1 += dt * l0
        l3 += dt * l2
        out[k - 1] = (l0, l1, l2, l3)
    return out


def _adjoint_covariances(dts: list[float], gains: list[tuple[float, ...]],
                         s_inv: list[tuple[float, float, float]]) -> list[list[float]]:
    """``Lambda_k`` (T, 10 upper triangle) with ``P_smooth_k = P_k - P_k Lambda_k P_k``.

    ``Lambda_{T-1} = 0``; ``L~_k = H^T S_k^-1 H + C_k^T Lambda_k C_k`` with
    ``C_k = I - K_k H``, ``Lambda_{k-1} = F^T L~_k F``.
    """
    n = len(gains)
    out: list[list[float]] = [[0.0] * 10] * n
    m00 = m01 = m02 = m03 = m11 = m12 = m13 = m22 = m23 = m33 = 0.0
    for k in range(n - 1, 0, -1):
        k00, k01, k10, k11, k20, k21, k30, k31 = gains[k]
        j00, j01, j11 = s_inv[k]
        # B = Lambda K (4x2)
        b00 = m00 * k00 + m01 * k10 + m02 * k20 + m03 * k30
        b01 = m00 * k01 + m01 * k11 + m02 * k21 + m03 * k31
        b10 = m01 * k00 + m11 * k10 + m12 * k20 + m13 * k30
        b11 = m01 * k01 + m11 * k11 + m12 * k21 + m13 * k31
        b20 = m02 * k00 + m12 * k10 + m22 * k20 + m23 * k30
        b21 = m02 * k01 + m12 * k11 + m22 * k21 + m23 * k31
        b30 = m03 * k00 + m13 * k10 + m23 * k20 + m33 * k30
        b31 = m03 * k01 + m13 * k11 + m23 * k21 + m33 * k31
        # G = K^T Lambda K (2x2, symmetric)
        g00 = k00 * b00 + k10 * b10 + k20 * b20 + k30 * b30
        g01 = k00 * b01 + k10 * b11 + k20 * b21 + k30 * b31
        g11 = k01 * b01 + k11 * b11 + k21 * b21 + k31 * b31
        # L~ = Lambda - Lambda K H - (Lambda K H)^T + H^T G H + H^T S^-1 H
        n00 = m00 - 2.0 * b00 + g00 + j00
        n01 = m01 - b10
        n02 = m02 - b01 - b20 + g01 + j01
        n03 = m03 - b30
        n12 = m12 - b11
        n22 = m22 - 2.0 * b21 + g11 + j11
        n23 = m23 - b31
        # Lambda_{k-1} = F^T L~ F, F = I + dt (e<-ve, n<-vn)
        dt = dts[k]
        m00 = n00
        m01 = dt * n00 + n01
        m02 = n02
        m03 = dt * n02 + n03
        m11 = dt * dt * n00 + 2.0 * dt * n01 + m11
        m12 = dt * n02 + n12
        m13 = dt * dt * n02 + dt * n03 + dt * n12 + m13
        m22 = n22
        m23 = dt * n22 + n23
        m33 = dt * dt * n22 + 2.0 * dt * n23 + m33
        out[k - 1] = [m00, m01, m02, m03, m11, m12, m13, m22, m23, m33]
    return out
