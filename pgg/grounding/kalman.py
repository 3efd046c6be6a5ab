"""Walking speed: a constant-velocity Kalman filter in local ENU, RTS smoothing.

State ``x = [east_m, v_east_mps, north_m, v_north_mps]`` (filterpy's
``Q_discrete_white_noise(block_size=2)`` order). Paper values: position sigma
10 m, white-noise acceleration sigma 1 m/s^2; speed = |v| * 3.6 km/h.
Filters take state and return state (:func:`kalman_step`; a window's
observations of a track at once, gated: :func:`gated_filter_run`), so the state
can live in the state store between windows. The single steps and
:func:`filter_track` equal filterpy's functional ``predict``/``update``.

Smoothing a whole track, robust to bled depths, is :mod:`pgg.grounding.robust`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]

KMH_PER_MPS = 3.6
#: Measurement matrix: the sensor observes east and north position, not velocity.
H = np.array([[1.0, 0.0, 0.0, 0.0],
              [0.0, 0.0, 1.0, 0.0]])
_VEL = np.array([1, 3])
_POS = np.array([0, 2])
_POS_POS = np.ix_(_POS, _POS)
_EYE4 = np.eye(4)
_STATE = struct.Struct("<BxxxId4d10d")
_TRIU = np.triu_indices(4)
#: Index of each (i, j) of a symmetric 4x4 in its row-major upper triangle.
_SYM = np.array([[0, 1, 2, 3], [1, 4, 5, 6], [2, 5, 7, 8], [3, 6, 8, 9]])


@dataclass(frozen=True)
class KalmanConfig:
    """Parameters of the constant-velocity filter.

    Attributes:
        sigma_pos_m: position sigma (m) of an observation without its own covariance
            (R = sigma^2 I); the paper's 10 m.
        accel_sigma_mps2: white-noise acceleration sigma (m/s^2); the paper's 1.
            Larger: follows speed changes faster, noisier speeds.
        init_speed_sigma_mps: prior sigma of each velocity component (m/s) at the
            first observation (prior mean 0).
        gate_chi2: innovation gate: an observation whose squared Mahalanobis
            innovation ``y^T S^-1 y`` exceeds this (chi-square, 2 dof; 13.8 is the
            99.9 % point) is an outlier — a depth sample that bled onto a nearer
            object — and is not folded in. None: every observation is used (the
            paper's filter).
        gate_max_gap_s: an observation arriving this long (s) after the last one
            the track accepted is always accepted, so a track cannot lock out.
            1 s: long enough that a person missed for a few frames (occlusion,
            a far, hard-to-see person) is still gated when seen again, so one
            bled depth after a gap cannot throw the track; short enough that a
            track that went wrong recovers within a second.
        gate_after_n: the gate applies only once a track has folded in this many
            observations (before that its prediction is no reference).
        outlier_k: robust smoothing (:func:`pgg.grounding.robust.robust_inliers`):
            an observation more than this many robust sigmas (or ``outlier_floor_m``, whichever is
            larger) from the track's robust trajectory is left out of the
            smoother. 3: a Gaussian inlier is left out with probability
            exp(-4.5) ~ 1 %. None: every observation is smoothed (the paper's).
        outlier_floor_m: smallest rejection radius (m). A person is ~0.5 m wide
            and the detection's point may fall anywhere on the body, so nearer
            points are never outliers; a bled depth moves a point by at least
            20 % of its range (1 m at 5 m).
        outlier_window_s: half-width (s) of the window whose densest quarter
            (:func:`pgg.grounding.robust.running_modes`) is the first robust
            reference. 0.5: a walker (<= 2 m/s) moves about a body width either
            side, and a 20 Hz track has ~20 samples in it, so the densest quarter
            stays on the person while bled depths, scattered along the ray, are
            under ~3/4 of them (a median: under half).
        outlier_passes: smoothing passes that re-decide the outliers against the
            smoothed trajectory after the first pass.
    """

    sigma_pos_m: float = 10.0
    accel_sigma_mps2: float = 1.0
    init_speed_sigma_mps: float = 2.0
    gate_chi2: float | None = 13.8
    gate_max_gap_s: float = 1.0
    gate_after_n: int = 3
    outlier_k: float | None = 3.0
    outlier_floor_m: float = 0.5
    outlier_window_s: float = 0.5
    outlier_passes: int = 2

    def __post_init__(self) -> None:
        for name in ("sigma_pos_m", "accel_sigma_mps2", "init_speed_sigma_mps",
                     "gate_max_gap_s", "outlier_floor_m", "outlier_window_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidInput(name, f"must be a finite number > 0, got {value!r}")
        if self.gate_chi2 is not None and not (math.isfinite(self.gate_chi2)
                                               and self.gate_chi2 > 0.0):
            raise InvalidInput("gate_chi2", f"must be None or a finite number > 0, "
                                            f"got {self.gate_chi2!r}")
        if self.outlier_k is not None and not (math.isfinite(self.outlier_k)
                                               and self.outlier_k > 0.0):
            raise InvalidInput("outlier_k", f"must be None or a finite number > 0, "
                                            f"got {self.outlier_k!r}")
        if self.outlier_passes < 0:
            raise InvalidInput("outlier_passes", f"must be >= 0, got {self.outlier_passes}")


@dataclass(frozen=True)
class KalmanState:
    """Filter state of one track after its latest observation.

    Attributes:
        x: float64 (4,) ``[e_m, ve_mps, n_m, vn_mps]`` in local ENU.
        P: float64 (4, 4) covariance of ``x`` (m^2, m^2/s, m^2/s^2).
        t_s: time (s) of the latest observation.
        n: observations folded in.
    """

    x: FloatArray
    P: FloatArray
    t_s: float
    n: int

    def to_bytes(self) -> bytes:
        """128 bytes: version, n, t_s, x (4 f8), upper triangle of P (10 f8)."""
        return _STATE.pack(1, self.n, self.t_s, *self.x, *self.P[_TRIU])

    @classmethod
    def from_bytes(cls, data: bytes) -> KalmanState:
        """Inverse of :meth:`to_bytes`.

        Raises:
            InvalidInput: wrong length or format version.
        """
        if len(data) != _STATE.size or data[0] != 1:
            raise InvalidInput("kalman_state", f"expected {_STATE.size} bytes of version 1")
        values = _STATE.unpack(data)
        P = np.zeros((4, 4))
        P[_TRIU] = values[7:]
        P = P + np.triu(P, 1).T
        return cls(np.array(values[3:7]), P, values[2], values[1])

    def to_dict(self) -> dict[str, object]:
        """JSON-safe dict."""
        return {"x": self.x.tolist(), "P": self.P.tolist(), "t_s": self.t_s, "n": self.n}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> KalmanState:
        """Inverse of :meth:`to_dict`."""
        try:
            x = np.asarray(data["x"], dtype=np.float64).reshape(4)
            P = np.asarray(data["P"], dtype=np.float64).reshape(4, 4)
            return cls(x, P, float(data["t_s"]), int(data["n"]))  # type: ignore[arg-type,call-overload]
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput("kalman_state", f"not a Kalman state dict: {exc}") from exc


def transition(dt_s: float) -> FloatArray:
    """F: constant velocity, position += velocity * dt, per axis."""
    F = _EYE4.copy()
    F[0, 1] = F[2, 3] = dt_s
    return F


def process_noise(dt_s: float, config: KalmanConfig) -> FloatArray:
    """Q: discrete white-noise acceleration of variance accel_sigma^2 over dt, per axis.

    filterpy's ``Q_discrete_white_noise(dim=2, dt, var, block_size=2)``, written out
    (same expressions, so the same bits) without its scipy ``block_diag`` call.
    """
    # per axis: G G^T var with G = [dt^2 / 2, dt] (position, velocity)
    q00, q01, q11 = .25 * dt_s**4, .5 * dt_s**3, dt_s**2
    out = np.array([[q00, q01, 0.0, 0.0],
                    [q01, q11, 0.0, 0.0],
                    [0.0, 0.0, q00, q01],
                    [0.0, 0.0, q01, q11]])
    result: FloatArray = out * config.accel_sigma_mps2 ** 2
    return result


def innovation_chi2(x: FloatArray, P: FloatArray, dt_s: float, z: FloatArray, R: FloatArray,
                    config: KalmanConfig) -> float:
    """Squared Mahalanobis distance ``y^T S^-1 y`` of observation ``z`` from the
    prediction of ``(x, P)`` over ``dt_s`` (chi-square with 2 dof for an inlier)."""
    F = transition(dt_s)
    x_p = F @ x
    P_p = F @ P @ F.T + process_noise(dt_s, config)
    y = z - x_p[_POS]
    S = P_p[_POS_POS] + R
    return float(y @ np.linalg.solve(S, y))


def predict_update(x: FloatArray, P: FloatArray, dt_s: float, z: FloatArray, R: FloatArray,
                   config: KalmanConfig) -> tuple[FloatArray, FloatArray]:
    """One constant-velocity predict over ``dt_s`` then a position update, unchecked.

    The same as :func:`gated_predict_update` without a gate: filterpy's functional
    ``predict(x, P, F, Q)`` then ``update(x, P, z, R, H)`` (Joseph form), written
    out for the constant-velocity ``F`` and the 0/1 ``H``, so it equals filterpy's
    to rounding. Callers check their inputs (:func:`kalman_step` does).

    Args:
        x: (4,) state; P: (4, 4) its covariance.
        dt_s: time since the state (s), > 0.
        z: (2,) observed east/north position (m); R: (2, 2) its covariance (m^2).
        config: filter parameters.
    """
    updated = gated_predict_update(x, P, dt_s, z, R, config, None)
    assert updated is not None  # no gate, never rejected
    return updated


def gated_predict_update(x: FloatArray, P: FloatArray, dt_s: float, z: FloatArray,
                         R: FloatArray, config: KalmanConfig, gate_chi2: float | None,
                         ) -> tuple[FloatArray, FloatArray] | None:
    """:func:`predict_update`, or None when the innovation ``y^T S^-1 y`` exceeds
    ``gate_chi2`` (the prediction is computed once for both; None: no gate).

    One step of :func:`gated_filter_run`'s arithmetic (:func:`filter_steps`).

    Raises:
        InvalidInput: ``dt_s`` is not > 0.
    """
    # one observation dt_s after a state at time 0, under a gate that always applies
    x_new, upper, _, _, rejected, _ = filter_steps(
        x.tolist(), P.ravel().tolist(), 0.0, 0, (float(dt_s),), (z.tolist(),), (R.tolist(),),
        config.accel_sigma_mps2 ** 2, gate_chi2, 0, math.inf)
    if upper is None:
        if rejected:
            return None
        raise InvalidInput("dt_s", f"must be > 0, got {dt_s!r}")
    return np.array(x_new), np.array(upper)[_SYM]


@dataclass(frozen=True)
class GatedRun:
    """What :func:`gated_filter_run` did with a track's observations.

    Attributes:
        state: the state after the last observation folded in; the given state
            itself where none was.
        accepted: observations folded in (``state.n`` less the given state's).
        rejected: indices of the observations the innovation gate rejected.
        skipped: indices of the observations not after the state's time when they
            came (a second detection of the track in one frame): neither folded
            in nor gated.
    """

    state: KalmanState
    accepted: int
    rejected: tuple[int, ...]
    skipped: tuple[int, ...]


def gated_filter_run(state: KalmanState, t_s: Sequence[float], z: FloatArray, R: FloatArray,
                     config: KalmanConfig | None = None) -> GatedRun:
    """Fold a track's observations into ``state`` one at a time, as the online filter
    does: :func:`gated_predict_update` per observation, to the bit.

    The gate (``config.gate_chi2``) applies to an observation once the state has
    folded in ``gate_after_n`` observations, the last of them less than
    ``gate_max_gap_s`` before it; an observation it rejects leaves the state as it
    was. An observation at or before the state's time is skipped. Between the
    steps the state stays in Python floats: a window folds in about a hundred
    person observations, and on 4x4 matrices numpy's per-call overhead is most of
    a step's cost.

    Args:
        state: the track's state before the observations.
        t_s: (N,) observation times (s), in the order they are folded in.
        z: (N, 2) observed east/north positions (m).
        R: (N, 2, 2) their covariances (m^2), finite and positive definite
            (unchecked, as for :func:`predict_update`).
        config: filter parameters.

    Returns:
        The final state, how many observations were folded in and which were
        rejected or skipped.
    """
    cfg = config or KalmanConfig()
    x, upper, t_last, n, rejected, skipped = filter_steps(
        state.x.tolist(), state.P.ravel().tolist(), state.t_s, state.n, t_s, z.tolist(),
        R.tolist(), cfg.accel_sigma_mps2 ** 2, cfg.gate_chi2, cfg.gate_after_n,
        cfg.gate_max_gap_s)
    accepted = n - state.n
    if upper is not None:
        state = KalmanState(np.array(x), np.array(upper)[_SYM], t_last, n)
    return GatedRun(state, accepted, tuple(rejected), tuple(skipped))


class StepRecord(NamedTuple):
    """Per accepted update of :func:`filter_steps`, what an RTS smoother's backward
    pass needs (:mod:`pgg.grounding.smoother`), appended in order.

    Attributes:
        xs: the filtered states, 4 floats each, flat.
        ps: the row-major upper triangles of their covariances, 10 floats each, flat.
        gains: the gains ``K`` (4x2, row-major, 8 floats).
        resid: ``S^-1 y`` (2 floats).
        s_inv: ``S^-1`` as (00, symmetrized 01, 11).
    """

    xs: list[float]
    ps: list[float]
    gains: list[tuple[float, ...]]
    resid: list[tuple[float, float]]
    s_inv: list[tuple[float, float, float]]


def filter_steps(x: list[float], P: list[float], t_s: float, n: int, t: Sequence[float],
                 z: Sequence[Sequence[float]], R: Sequence[Sequence[Sequence[float]]],
                 accel_var: float, gate_chi2: float | None, gate_after_n: int,
                 gate_max_gap_s: float, record: StepRecord | None = None,
                 ) -> tuple[list[float], list[float] | None, float, int, list[int], list[int]]:
    """The constant-velocity filter's steps on Python floats: :func:`gated_filter_run`'s,
    and the forward pass of :mod:`pgg.grounding.smoother` (no gate, ``record``).

    filterpy's functional ``predict(x, P, F, Q)`` then ``update(x, P, z, R, H)``
    (Joseph form), written out for the constant-velocity ``F`` and the 0/1 ``H``.

    Args:
        x: (4,) state; P: its (4, 4) covariance, row-major (16,), symmetric or not.
        t_s: the state's time (s); n: observations it has folded in.
        t: (N,) times (s); z: (N, 2) positions (m); R: (N, 2, 2) covariances (m^2).
        accel_var: white-noise acceleration variance (m^2/s^4).
        gate_chi2, gate_after_n, gate_max_gap_s: the gate (:class:`KalmanConfig`).
        record: where each accepted update's state, covariance, gain and
            innovation terms are appended; None: not kept.

    Returns:
        ``(x (4,), upper (10,), t_s, n, rejected, skipped)``: the final state with
        the row-major upper triangle of its covariance (None where no observation
        was folded in: ``P`` is then the given one), its time and count, and the
        indices of the rejected and the skipped observations.
    """
    x0, x1, x2, x3 = x
    p00, p01, p02, p03, p10, p11, p12, p13, p20, p21, p22, p23, p30, p31, p32, p33 = P
    n_given = n
    rejected: list[int] = []
    skipped: list[int] = []
    band = math.nan if gate_chi2 is None else _GATE_BAND * gate_chi2
    for k, t_k in enumerate(t):
        if t_k <= t_s:
            skipped.append(k)
            continue
        dt = t_k - t_s
        # predict: F P F^T + Q with F = I + dt (e <- v_e, n <- v_n): rows 0 and 2
        # += dt * rows 1 and 3, then columns 0 and 2 += dt * columns 1 and 3, then
        # Q per axis (process_noise), each entry summed in that order; b: row 0 or
        # 2 before the columns' turn and Q
        q00, q01, q11 = .25 * dt**4 * accel_var, .5 * dt**3 * accel_var, dt**2 * accel_var
        b01 = p01 + dt * p11
        b03 = p03 + dt * p13
        b21 = p21 + dt * p31
        b23 = p23 + dt * p33
        a00 = (p00 + dt * p10) + dt * b01 + q00
        a02 = (p02 + dt * p12) + dt * b03
        a10 = p10 + dt * p11 + q01
        a12 = p12 + dt * p13
        a20 = (p20 + dt * p30) + dt * b21
        a22 = (p22 + dt * p32) + dt * b23 + q00
        a30 = p30 + dt * p31
        a32 = p32 + dt * p33 + q01
        e = x0 + dt * x1
        o = x2 + dt * x3
        # update: H picks e and n
        (r00, r01), (r10, r11) = R[k]
        z0, z1 = z[k]
        y0, y1 = z0 - e, z1 - o
        s00, s01, s10, s11 = a00 + r00, a02 + r01, a20 + r10, a22 + r11
        det = s00 * s11 - s01 * s10
        i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
        if gate_chi2 is not None and n >= gate_after_n and dt < gate_max_gap_s:
            chi2 = y0 * (i00 * y0 + i01 * y1) + y1 * (i10 * y0 + i11 * y1)
            # outside the band the closed form decides, as _exceeds would
            if (chi2 > gate_chi2 if abs(chi2 - gate_chi2) > band
                    else _exceeds(chi2, (s00, s01, s10, s11), (y0, y1), gate_chi2)):
                rejected.append(k)
                continue
        # K = P H^T S^-1
        k00, k01 = a00 * i00 + a02 * i10, a00 * i01 + a02 * i11
        k10, k11 = a10 * i00 + a12 * i10, a10 * i01 + a12 * i11
        k20, k21 = a20 * i00 + a22 * i10, a20 * i01 + a22 * i11
        k30, k31 = a30 * i00 + a32 * i10, a30 * i01 + a32 * i11
        x0, x1, x2, x3 = (e + k00 * y0 + k01 * y1, x1 + k10 * y0 + k11 * y1,
                          o + k20 * y0 + k21 * y1, x3 + k30 * y0 + k31 * y1)
        # (I - K H) P: filterpy's Joseph form (I - K H) P (I - K H)^T + K R K^T is
        # the same matrix for this optimal gain; the upper triangle, mirrored,
        # keeps P symmetric to the bit. Its (0, 1), (0, 3), (1, 1), (1, 3), (2, 3)
        # and (3, 3) before the update: b01 + q01, b03, p11 + q11, p13, b23 + q01
        # and p33 + q11.
        p00 = a00 - k00 * a00 - k01 * a02
        p01 = p10 = (b01 + q01) - k00 * a10 - k01 * a12
        p02 = p20 = a02 - k00 * a20 - k01 * a22
        p03 = p30 = b03 - k00 * a30 - k01 * a32
        p11 = (p11 + q11) - k10 * a10 - k11 * a12
        p12 = p21 = a12 - k10 * a20 - k11 * a22
        p13 = p31 = p13 - k10 * a30 - k11 * a32
        p22 = a22 - k20 * a20 - k21 * a22
        p23 = p32 = (b23 + q01) - k20 * a30 - k21 * a32
        p33 = (p33 + q11) - k30 * a30 - k31 * a32
        t_s = t_k
        n += 1
        if record is not None:
            record.xs.extend((x0, x1, x2, x3))
            record.ps.extend((p00, p01, p02, p03, p11, p12, p13, p22, p23, p33))
            record.gains.append((k00, k01, k10, k11, k20, k21, k30, k31))
            record.resid.append((i00 * y0 + i01 * y1, i10 * y0 + i11 * y1))
            record.s_inv.append((i00, 0.5 * (i01 + i10), i11))
    upper = None if n == n_given else [p00, p01, p02, p03, p11, p12, p13, p22, p23, p33]
    return [x0, x1, x2, x3], upper, t_s, n, rejected, skipped


#: Relative band around the gate within which :func:`_exceeds` re-checks with a solve.
_GATE_BAND = 1e-6


def _exceeds(chi2: float, S: tuple[float, float, float, float], y: tuple[float, float],
             gate_chi2: float) -> bool:
    """Whether ``y^T S^-1 y > gate_chi2``, as ``y @ np.linalg.solve(S, y)`` decides.

    ``chi2``, the closed-form 2x2 product with the inverse (needed for the gain
    anyway), differs from the solve only by rounding, so it decides every
    innovation outside a narrow band around the gate; inside the band the solve
    decides. ``S`` is ``(s00, s01, s10, s11)``.
    """
    if abs(chi2 - gate_chi2) > _GATE_BAND * gate_chi2:
        return chi2 > gate_chi2
    yy = np.array(y)
    return float(yy @ np.linalg.solve(np.array(S).reshape(2, 2), yy)) > gate_chi2


def measurement_noise(R: FloatArray | None, n: int, config: KalmanConfig) -> FloatArray:
    """R (n, 2, 2): the observations' own covariances, else sigma_pos^2 I."""
    if R is None:
        return np.broadcast_to(np.eye(2) * config.sigma_pos_m ** 2, (n, 2, 2))
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (n, 2, 2):
        raise InvalidInput("R", f"expected shape ({n}, 2, 2), got {R.shape}")
    if not np.isfinite(R).all():
        raise InvalidInput("R", "must be finite")
    if (np.linalg.eigvalsh(0.5 * (R + R.transpose(0, 2, 1))) <= 0.0).any():
        raise InvalidInput("R", "must be positive definite")
    return R


def check_track(t_s: npt.ArrayLike, z: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    zz = np.asarray(z, dtype=np.float64)
    if zz.shape != (len(t), 2):
        raise InvalidInput("z", f"expected shape ({len(t)}, 2), got {zz.shape}")
    if not (np.isfinite(t).all() and np.isfinite(zz).all()):
        raise InvalidInput("t_s" if not np.isfinite(t).all() else "z", "must be finite")
    if len(t) and (np.diff(t) <= 0.0).any():
        bad = int(np.flatnonzero(np.diff(t) <= 0.0)[0]) + 1
        raise InvalidInput(f"t_s[{bad}]", "times must be strictly increasing")
    return t, zz


def kalman_init(t_s: float, z: npt.ArrayLike, R: npt.ArrayLike | None = None,
                config: KalmanConfig | None = None) -> KalmanState:
    """State from a first position ``z`` (2,) (m) with covariance ``R`` (2, 2) or sigma_pos^2 I."""
    cfg = config or KalmanConfig()
    t, zz = check_track([t_s], np.asarray(z, dtype=np.float64).reshape(1, 2))
    r = measurement_noise(None if R is None else np.asarray(R).reshape(1, 2, 2), 1, cfg)[0]
    x = np.array([zz[0, 0], 0.0, zz[0, 1], 0.0])
    P = np.diag([0.0, cfg.init_speed_sigma_mps ** 2, 0.0, cfg.init_speed_sigma_mps ** 2])
    P[np.ix_([0, 2], [0, 2])] = r  # position covariance = the first observation's
    return KalmanState(x, P, float(t[0]), 1)


def kalman_step(state: KalmanState, t_s: float, z: npt.ArrayLike,
                R: npt.ArrayLike | None = None,
                config: KalmanConfig | None = None) -> KalmanState:
    """Predict ``state`` to ``t_s`` and update it with position ``z`` (2,) (m).

    Raises:
        InvalidInput: ``t_s`` is not after ``state.t_s``, or non-finite input.
    """
    cfg = config or KalmanConfig()
    check_track([state.t_s, t_s], np.vstack([np.zeros(2), np.asarray(z, np.float64).reshape(2)]))
    r = measurement_noise(None if R is None else np.asarray(R).reshape(1, 2, 2), 1, cfg)[0]
    dt = float(t_s) - state.t_s
    x, P = predict_update(state.x, state.P, dt, np.asarray(z, np.float64).reshape(2), r, cfg)
    return KalmanState(x, P, float(t_s), state.n + 1)


def filter_track(t_s: npt.ArrayLike, z: npt.ArrayLike, R: npt.ArrayLike | None = None,
                 config: KalmanConfig | None = None
                 ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Forward filter over a whole track.

    Args:
        t_s: (T,) strictly increasing times (s).
        z: (T, 2) positions, east/north (m).
        R: (T, 2, 2) position covariances (m^2), or None for sigma_pos^2 I.
        config: filter parameters.

    Returns:
        ``(xs (T, 4), Ps (T, 4, 4), Fs (T, 4, 4), Qs (T, 4, 4))``; ``Fs[k]``/``Qs[k]``
        propagate step k to k+1 (the last ones are identity / zero), as
        :func:`filterpy.kalman.rts_smoother` expects.
    """
    cfg = config or KalmanConfig()
    t, zz = check_track(t_s, z)
    if len(t) == 0:
        raise InvalidInput("t_s", "a track needs at least one observation")
    rr = measurement_noise(None if R is None else np.asarray(R), len(t), cfg)
    xs, Ps = np.zeros((len(t), 4)), np.zeros((len(t), 4, 4))
    Fs = np.tile(np.eye(4), (len(t), 1, 1))
    Qs = np.zeros((len(t), 4, 4))
    state = kalman_init(t[0], zz[0], rr[0], cfg)
    xs[0], Ps[0] = state.x, state.P
    for k in range(1, len(t)):  # a Kalman filter is sequential in time, per track
        Fs[k - 1], Qs[k - 1] = transition(t[k] - t[k - 1]), process_noise(t[k] - t[k - 1], cfg)
        state = kalman_step(state, t[k], zz[k], rr[k], cfg)
        xs[k], Ps[k] = state.x, state.P
    return xs, Ps, Fs, Qs


def speed_kmh(x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Speed and its 1-sigma (km/h) from states ``x`` (T, 4) and covariances ``P`` (T, 4, 4).

    Delta method: ``sigma = sqrt(g^T P_v g)`` with ``g = v / |v|``; where
    ``|v| ~ 0`` the gradient is undefined and ``sqrt(trace(P_v) / 2)`` is used.
    """
    v = x[:, _VEL]
    P_v = P[:, _VEL[:, None], _VEL[None, :]]
    speed = np.hypot(v[:, 0], v[:, 1])
    small = speed < 1e-9
    g = v / np.where(small, 1.0, speed)[:, None]
    var = np.einsum("ti,tij,tj->t", g, P_v, g)
    var = np.where(small, 0.5 * np.trace(P_v, axis1=1, axis2=2), var)
    return speed * KMH_PER_MPS, np.sqrt(np.maximum(var, 0.0)) * KMH_PER_MPS
