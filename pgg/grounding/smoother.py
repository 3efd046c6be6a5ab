"""Fast constant-velocity forward filter and RTS smoother, for checked tracks.

The same model as :mod:`pgg.grounding.kalman` (state ``[e_m, ve_mps, n_m,
vn_mps]``, ``F = I + dt`` per axis, filterpy's discrete white-noise ``Q``, ``H``
picking east and north), for inputs its callers have already checked (strictly
increasing times, finite values, positive-definite ``R``).

Why not filterpy: its ``rts_smoother`` and a per-observation ``kalman_step`` cost
about 50 us a step in numpy 4x4 calls and one 4x4 inverse per step, and person
history is smoothed every window once it is folded (:mod:`pgg.grounding.fold`).
Here the forward pass is :func:`pgg.grounding.kalman.gated_predict_update`
written out on Python floats in one loop (the same operations in the same
order, so the filtered states equal :func:`pgg.grounding.kalman.filter_track`'s
to the bit for symmetric ``R``). The online filter's loop
(:func:`pgg.grounding.kalman.gated_filter_run`) is the same arithmetic, kept
apart on purpose: it gates and carries a covariance that may not be symmetric
(a new track's is its first ``R`` as given), where this one keeps the upper
triangle and records every step's gain for the backward pass, in the fold's hot
loop (a shared loop would pay the other's work on every step). The backward
pass is the modified Bryson-Frazier form of the RTS smoother (Bierman 1977): it
runs on the adjoint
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

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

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
        dts = [0.0, *np.diff(t_s, prepend=start[0]).tolist()]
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
             ) -> tuple[list[float], list[float], list[tuple[float, ...]],
                        list[tuple[float, float]], list[tuple[float, float, float]]]:
    """Kalman filter: per step the filtered state (4, flat), the upper triangle of
    its covariance (10, flat), and for the backward pass the gain ``K`` (4x2, row-major),
    ``S^-1 y`` (2) and ``S^-1`` (00, symmetrized 01, 11); step 0 has no update
    (its gain and residual are zeros, never read). Step 0 is the first observation,
    or ``start`` (time, state, covariance's upper triangle) when given: then every
    observation is an update, one step each after it."""
    if start is None:
        (z0, z1), ((r00, r01), (_, r11)) = z[0], R[0]
        x0, x1, x2, x3 = z0, 0.0, z1, 0.0
        p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = (
            r00, 0.0, r01, 0.0, v0_var, 0.0, 0.0, r11, 0.0, v0_var)
        t_prev, first = t[0], 1
    else:
        t_prev, (x0, x1, x2, x3), (p00, p01, p02, p03, p11, p12, p13, p22, p23, p33) = start
        first = 0
    xs = [x0, x1, x2, x3]
    ps = [p00, p01, p02, p03, p11, p12, p13, p22, p23, p33]
    gains: list[tuple[float, ...]] = [(0.0,) * 8]
    resid = [(0.0, 0.0)]
    s_inv = [(0.0, 0.0, 0.0)]
    for k in range(first, len(t)):
        tk = t[k]
        dt = tk - t_prev
        t_prev = tk
        # predict, as gated_predict_update: rows 0 and 2 += dt * rows 1 and 3, then
        # columns 0 and 2 += dt * columns 1 and 3, then Q. Only (0, 2) and (2, 0)
        # round differently; both are kept.
        b01 = p01 + dt * p11
        b03 = p03 + dt * p13
        a00 = (p00 + dt * p01) + dt * b01
        a02 = (p02 + dt * p12) + dt * b03
        c1 = p12 + dt * p13
        c3 = p23 + dt * p33
        a20 = (p02 + dt * p03) + dt * c1
        a22 = (p22 + dt * p23) + dt * c3
        a10 = b01
        a12 = c1
        a30 = b03
        a32 = c3
        q00, q01, q11 = .25 * dt**4 * var, .5 * dt**3 * var, dt**2 * var
        a00 += q00
        a22 += q00
        a10 += q01
        a32 += q01
        a11 = p11 + q11
        a33 = p33 + q11
        # a01 = a10, a03 = a30, a12 = a21, a13 = a31 = p13, a23 = a32 (bit for bit)
        x0 += dt * x1
        x2 += dt * x3
        (r00, r01), (r10, r11) = R[k]
        zk = z[k]
        y0, y1 = zk[0] - x0, zk[1] - x2
        s00, s01, s10, s11 = a00 + r00, a02 + r01, a20 + r10, a22 + r11
        det = s00 * s11 - s01 * s10
        i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
        k00, k01 = a00 * i00 + a02 * i10, a00 * i01 + a02 * i11
        k10, k11 = a10 * i00 + a12 * i10, a10 * i01 + a12 * i11
        k20, k21 = a20 * i00 + a22 * i10, a20 * i01 + a22 * i11
        k30, k31 = a30 * i00 + a32 * i10, a30 * i01 + a32 * i11
        x0, x1, x2, x3 = (x0 + k00 * y0 + k01 * y1, x1 + k10 * y0 + k11 * y1,
                          x2 + k20 * y0 + k21 * y1, x3 + k30 * y0 + k31 * y1)
        # (I - K H) P, upper triangle (gated_predict_update's update)
        p00 = a00 - k00 * a00 - k01 * a02
        p01 = a10 - k00 * a10 - k01 * a12
        p02 = a02 - k00 * a20 - k01 * a22
        p03 = a30 - k00 * a30 - k01 * a32
        p11 = a11 - k10 * a10 - k11 * a12
        p12 = a12 - k10 * a20 - k11 * a22
        p13 = p13 - k10 * a30 - k11 * a32
        p22 = a22 - k20 * a20 - k21 * a22
        p23 = a32 - k20 * a30 - k21 * a32
        p33 = a33 - k30 * a30 - k31 * a32
        xs += (x0, x1, x2, x3)
        ps += (p00, p01, p02, p03, p11, p12, p13, p22, p23, p33)
        gains.append((k00, k01, k10, k11, k20, k21, k30, k31))
        resid.append((i00 * y0 + i01 * y1, i10 * y0 + i11 * y1))
        s_inv.append((i00, 0.5 * (i01 + i10), i11))
    return xs, ps, gains, resid, s_inv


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
