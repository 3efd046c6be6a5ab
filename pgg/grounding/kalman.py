"""Walking speed: a constant-velocity Kalman filter in local ENU, RTS smoothing.

State ``x = [east_m, v_east_mps, north_m, v_north_mps]`` (filterpy's
``Q_discrete_white_noise(block_size=2)`` order). Paper values: position sigma
10 m, white-noise acceleration sigma 1 m/s^2; speed = |v| * 3.6 km/h.
Filters take state and return state (:func:`kalman_step`; a window's
observations of a track at once, gated: :func:`gated_filter_run`), so the state
can live in the state store between windows; :func:`smooth_track` runs a whole track
(filter + RTS) when a recording is finalized, and on a person's kept history when
it is folded (:mod:`pgg.grounding.fold`), then seeded with the filtered state
the fold kept (a :class:`Prior`). The single steps and
:func:`filter_track` equal filterpy's functional ``predict``/``update``; the
smoother is :mod:`pgg.grounding.smoother`'s, equal to filterpy's ``rts_smoother``
to rounding at a fraction of its cost.

Smoothing is robust (:func:`robust_inliers`): stereo depth now and then bleeds
onto a nearer occluder and moves a point metres along its ray, often for a
third of the samples and sometimes for the first ones of a track, where an
online gate has no reference yet. The smoother therefore re-decides, from the
whole track, which observations belong to the person: those near a running
median of the positions, then near the smoothed trajectory itself.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.grounding import smoother
from pgg.grounding.smoother import Prior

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
        outlier_k: robust smoothing (:func:`robust_inliers`): an observation more
            than this many robust sigmas (or ``outlier_floor_m``, whichever is
            larger) from the track's robust trajectory is left out of the
            smoother. 3: a Gaussian inlier is left out with probability
            exp(-4.5) ~ 1 %. None: every observation is smoothed (the paper's).
        outlier_floor_m: smallest rejection radius (m). A person is ~0.5 m wide
            and the detection's point may fall anywhere on the body, so nearer
            points are never outliers; a bled depth moves a point by at least
            20 % of its range (1 m at 5 m).
        outlier_window_s: half-width (s) of the running median that is the first
            robust reference. 0.5: a walker (<= 2 m/s) moves about a body width
            either side, and a 20 Hz track has ~20 samples in it, so a median
            stays on the person while fewer than half of them are outliers.
        outlier_passes: smoothing passes that re-decide the outliers against the
            smoothed trajectory after the running-median pass.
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

    One step of :func:`gated_filter_run`'s arithmetic (:func:`_gated_steps`).

    Raises:
        InvalidInput: ``dt_s`` is not > 0.
    """
    # one observation dt_s after a state at time 0, under a gate that always applies
    x_new, upper, _, _, rejected, _ = _gated_steps(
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
    x, upper, t_last, n, rejected, skipped = _gated_steps(
        state.x.tolist(), state.P.ravel().tolist(), state.t_s, state.n, t_s, z.tolist(),
        R.tolist(), cfg.accel_sigma_mps2 ** 2, cfg.gate_chi2, cfg.gate_after_n,
        cfg.gate_max_gap_s)
    accepted = n - state.n
    if upper is not None:
        state = KalmanState(np.array(x), np.array(upper)[_SYM], t_last, n)
    return GatedRun(state, accepted, tuple(rejected), tuple(skipped))


def _gated_steps(x: list[float], P: list[float], t_s: float, n: int, t: Sequence[float],
                 z: Sequence[Sequence[float]], R: Sequence[Sequence[Sequence[float]]],
                 accel_var: float, gate_chi2: float | None, gate_after_n: int,
                 gate_max_gap_s: float,
                 ) -> tuple[list[float], list[float] | None, float, int, list[int], list[int]]:
    """The steps of :func:`gated_filter_run` on Python floats.

    filterpy's functional ``predict(x, P, F, Q)`` then ``update(x, P, z, R, H)``
    (Joseph form), written out for the constant-velocity ``F`` and the 0/1 ``H``.

    Args:
        x: (4,) state; P: its (4, 4) covariance, row-major (16,), symmetric or not.
        t_s: the state's time (s); n: observations it has folded in.
        t: (N,) times (s); z: (N, 2) positions (m); R: (N, 2, 2) covariances (m^2).
        accel_var: white-noise acceleration variance (m^2/s^4).
        gate_chi2, gate_after_n, gate_max_gap_s: the gate (:class:`KalmanConfig`).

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


def _measurement_noise(R: FloatArray | None, n: int, config: KalmanConfig) -> FloatArray:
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


def _check_track(t_s: npt.ArrayLike, z: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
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
    t, zz = _check_track([t_s], np.asarray(z, dtype=np.float64).reshape(1, 2))
    r = _measurement_noise(None if R is None else np.asarray(R).reshape(1, 2, 2), 1, cfg)[0]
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
    _check_track([state.t_s, t_s], np.vstack([np.zeros(2), np.asarray(z, np.float64).reshape(2)]))
    r = _measurement_noise(None if R is None else np.asarray(R).reshape(1, 2, 2), 1, cfg)[0]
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
    t, zz = _check_track(t_s, z)
    if len(t) == 0:
        raise InvalidInput("t_s", "a track needs at least one observation")
    rr = _measurement_noise(None if R is None else np.asarray(R), len(t), cfg)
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


@dataclass(frozen=True)
class SpeedTrack:
    """Smoothed kinematics of one track.

    Attributes:
        t_s: (T,) times (s).
        x: (T, 4) smoothed states; P: (T, 4, 4) their covariances.
        speed_kmh: (T,) smoothed speed; speed_sigma_kmh: (T,) its 1-sigma.
        inliers: bool (N,) over the N observations given to :func:`smooth_track`:
            which of them are the T smoothed ones (the rest were outliers).
        residual_quartile_m: lower quartile (m) of the N observations' distances
            from their robust references, before pooling with a
            :class:`RobustScale`: the smallest of the smoothing passes' and the
            left-out running median's (:func:`_inliers`; NaN where no outliers
            were decided).
        x_filtered, P_filtered: (T, 4) and (T, 4, 4) the forward filter's states
            and covariances (a fold keeps one as the next smoothing's
            :class:`Prior`); None where not given.
    """

    t_s: FloatArray
    x: FloatArray
    P: FloatArray
    speed_kmh: FloatArray
    speed_sigma_kmh: FloatArray
    inliers: npt.NDArray[np.bool_]
    residual_quartile_m: float = math.nan
    x_filtered: FloatArray | None = None
    P_filtered: FloatArray | None = None

    def prior_at(self, i: int) -> Prior:
        """The filtered state after smoothed sample ``i``, as a :class:`Prior`."""
        if self.x_filtered is None or self.P_filtered is None:
            raise ValueError("this SpeedTrack holds no filtered states")
        return Prior(float(self.t_s[i]), self.x_filtered[i].copy(), self.P_filtered[i].copy())

    @property
    def mean_speed_kmh(self) -> float:
        """Mean smoothed speed over the track (km/h)."""
        return float(self.speed_kmh.mean())


def _forward(t: FloatArray, z: FloatArray, R: FloatArray, config: KalmanConfig,
             prior: Prior | None = None) -> smoother.FilterPass:
    """The forward pass of :func:`filter_track` on a checked track (its states to the
    bit for symmetric ``R``), kept for the fast RTS smoother of :mod:`.smoother`;
    from ``prior`` where given."""
    return smoother.forward(t, z, R, config.accel_sigma_mps2 ** 2,
                            config.init_speed_sigma_mps ** 2, prior)


#: Fewest samples in a running-median window (a median of one or two is no reference).
_MIN_WINDOW = 5
#: Lower quartile of the residual distances: the robust sigma's quantile.
_SIGMA_QUANTILE = 0.25


def lower_quartile(d: FloatArray) -> float:
    """``np.quantile(d, 0.25)`` of finite ``d`` (N,), N >= 1, to the bit, by a
    partition (numpy's 'linear' method and its interpolation, at ~1/15 of its
    cost: each robust smoothing takes three or four)."""
    n = len(d)
    h = (n - 1) * _SIGMA_QUANTILE
    i = math.floor(h)
    if i + 1 >= n:
        return float(np.max(d))
    part = np.partition(d, (i, i + 1))
    a, b = float(part[i]), float(part[i + 1])
    gamma = h - i
    diff = b - a
    return b - diff * (1.0 - gamma) if gamma >= 0.5 else a + diff * gamma


def running_median(t_s: FloatArray, z: FloatArray, half_s: float) -> FloatArray:
    """Component-wise median (T, 2) of the positions within ``+-half_s`` of each time.

    A window with fewer than 5 samples (sparse or short tracks) takes the
    5 nearest by index instead.
    """
    return running_medians(t_s, z, half_s)[0]


def running_medians(t_s: FloatArray, z: FloatArray, half_s: float,
                    ) -> tuple[FloatArray, FloatArray]:
    """:func:`running_median` (T, 2), and the same medians with each position left
    out of its own window (T, 2; NaN for T < 2), from one sort.

    A window's median is pulled toward each of its points, most where the window
    is small (5 samples: the point is often its own median); without the point,
    its distance from the median holds the neighbours' spread.
    """
    n = len(t_s)
    k = np.arange(n)
    lo = np.minimum(np.searchsorted(t_s, t_s - half_s, "left"),
                    np.clip(k - _MIN_WINDOW // 2, 0, max(n - _MIN_WINDOW, 0)))
    hi = np.maximum(np.searchsorted(t_s, t_s + half_s, "right"),
                    np.minimum(lo + _MIN_WINDOW, n))
    count = hi - lo
    width = int(count.max())
    idx = lo[:, None] + np.arange(width)[None, :]  # (T, W), padded past hi with NaN
    inside = idx < hi[:, None]
    windows = np.sort(np.where(inside[:, :, None], z[np.minimum(idx, n - 1)], np.nan), axis=1)
    # NaN sorts last: the middle one (or two) of each window's ``count`` values, as
    # ``np.nanmedian(windows, axis=1)`` takes them (the same bits, ~7x faster)
    lower = np.take_along_axis(windows, ((count - 1) // 2)[:, None, None], axis=1)[:, 0]
    upper = np.take_along_axis(windows, (count // 2)[:, None, None], axis=1)[:, 0]
    out: FloatArray = (lower + upper) / 2.0
    if n < 2:
        return out, np.full_like(out, np.nan)
    # without the point: its rank r in each axis's sorted window (one of equal
    # values, which removes the same multiset); the others' middle positions p
    # are p (p < r) or p + 1 in the sorted window
    rank = (windows < z[:, None, :]).sum(axis=1)  # (T, 2); NaN compares False
    rest = (count - 1)[:, None]

    def middle(pos: npt.NDArray[np.int64]) -> FloatArray:
        at = pos + (pos >= rank)
        taken: FloatArray = np.take_along_axis(windows, at[:, None, :], axis=1)[:, 0]
        return taken

    left_out: FloatArray = (middle((rest - 1) // 2) + middle(rest // 2)) / 2.0
    return out, left_out


@dataclass(frozen=True)
class RobustScale:
    """The robust residual scale of a track's earlier, folded part.

    A long track is smoothed a few seconds at a time when its history is folded
    (:mod:`pgg.grounding.fold`); the outlier decisions of each part use the lower
    quartile of the part's residual distances pooled with those of the parts
    before it, weighted by observations, as the whole track's quartile pools
    every observation. Alone, a part's quartile is noisy (a few seconds of
    residuals). What a part adds to the pool is the smallest of its own
    quartiles (:func:`_inliers`), never one from a pass that widened: a pass that
    accepted bled depths smooths through them, which widens every residual, and
    a pool fed that quartile widened the next part's threshold, which accepted
    more (on a simulated 120 s walker with a third of its depths bled, the folds
    came to accept 726 of 758 bled depths, smoothing the whole track 2).

    Attributes:
        quartile_sum_m: sum over the earlier parts of quartile (m) times weight.
        weight: their observations.
    """

    quartile_sum_m: float
    weight: int

    def pooled(self, quartile_m: float, n: int) -> float:
        """The pooled lower quartile (m) with a part of ``n`` distances whose own is
        ``quartile_m``."""
        return (self.quartile_sum_m + quartile_m * n) / (self.weight + n)


def _inside(d: FloatArray, config: KalmanConfig, scale: RobustScale | None = None,
            cap_m: float = math.inf) -> tuple[npt.NDArray[np.bool_], float, float]:
    """Distances within ``max(k sigma, floor)``, sigma from the lower quartile of ``d``
    (pooled with ``scale``, at most ``cap_m``); that quartile before pooling and the
    one used (m).

    For 2-D Gaussian residuals ``d`` is Rayleigh: its q-quantile is
    ``sigma sqrt(-2 ln(1 - q))``. The lower quartile stays among the inliers while
    outliers are fewer than ~3/4 of the samples (the median only below 1/2).
    """
    assert config.outlier_k is not None
    own = lower_quartile(d)
    q = min(own if scale is None else scale.pooled(own, len(d)), cap_m)
    sigma = q / math.sqrt(-2.0 * math.log1p(-_SIGMA_QUANTILE))
    inside: npt.NDArray[np.bool_] = d <= max(config.outlier_k * sigma, config.outlier_floor_m)
    return inside, own, q


def robust_inliers(t_s: npt.ArrayLike, z: npt.ArrayLike, R: npt.ArrayLike | None = None,
                   config: KalmanConfig | None = None) -> npt.NDArray[np.bool_]:
    """Which observations of a track are the person's (bool (T,)), for smoothing.

    First pass: distance of each position from the running median
    (``outlier_window_s``); then ``outlier_passes`` times: smooth the current
    inliers and take each position's distance from the smoothed trajectory
    (interpolated in time at the others). An observation is an inlier within
    ``max(outlier_k sigma, outlier_floor_m)``, sigma being the track's robust
    residual scale (:func:`_inside`): it is learned from the track, since the
    positions' covariances ``R`` also hold the pose error, which is common to
    the track's points and does not separate them. A smoothing pass may narrow
    the threshold, never widen it past the pass before's nor past the one of the
    distances from the running median without each point (which no threshold
    decided): residuals that grow from pass to pass grow because the smoothing
    went through accepted outliers, and where a third of a few seconds' depths
    bled, a widening threshold accepted more of them each pass. All True when
    ``outlier_k`` is None, for tracks under 5 samples, or when fewer than 2
    would remain.

    Args:
        t_s: (T,) strictly increasing times (s).
        z: (T, 2) positions, east/north (m).
        R: (T, 2, 2) position covariances (m^2) for the smoothing passes, or None.
        config: filter parameters.
    """
    cfg = config or KalmanConfig()
    t, zz = _check_track(t_s, z)
    rr = _measurement_noise(None if R is None else np.asarray(R), len(t), cfg)
    return _inliers(t, zz, rr, cfg)[0]


#: The last smoothing pass of :func:`_inliers`: its forward pass and smoothed means.
_Pass = tuple[smoother.FilterPass, FloatArray]


def _inliers(t: FloatArray, zz: FloatArray, rr: FloatArray, cfg: KalmanConfig,
             scale: RobustScale | None = None, prior: Prior | None = None,
             ) -> tuple[npt.NDArray[np.bool_], _Pass | None, float]:
    """:func:`robust_inliers` of a checked track and its (T, 2, 2) noise, the
    smoothing of those inliers where a pass already computed it (else None), and
    the smallest unpooled residual quartile (m) of the smoothing passes and the
    left-out running median (:func:`running_medians`), what the part adds to a
    :class:`RobustScale` (NaN: no decision). Every
    smoothing pass starts from ``prior`` where given (the running-median pass has
    none).

    A pass that keeps the inliers it was given ends the passes: every later one
    would smooth the same observations and decide the same again.
    """
    every = np.ones(len(t), dtype=bool)
    if cfg.outlier_k is None or len(t) < _MIN_WINDOW:
        return every, None, math.nan
    median, left_out = running_medians(t, zz, cfg.outlier_window_s)
    use = _inside(np.hypot(*(zz - median).T), cfg, scale)[0]
    # the smoothing passes' bound: the quartile of the distances from the running
    # median without each point, which no threshold (nor any outlier one accepted)
    # moved; on outlier-free walkers at 1-20 Hz it changed at most 3 decisions in
    # 60-1200, where the median with the point is up to 5x (often inf x) too small
    own = lower_quartile(np.hypot(*(zz - left_out).T))
    cap = own if scale is None else scale.pooled(own, len(t))
    for _ in range(cfg.outlier_passes):
        if use.sum() < 2:
            break
        fp = _forward(t[use], zz[use], rr[use], cfg, prior)
        xs = smoother.smoothed_means(fp)
        pos = np.column_stack([np.interp(t, t[use], xs[:, 0]), np.interp(t, t[use], xs[:, 2])])
        again, own_again, cap = _inside(np.hypot(*(zz - pos).T), cfg, scale, cap)
        own = min(own, own_again)
        if np.array_equal(again, use):
            return use, (fp, xs), own
        use = again
    return (use, None, own) if use.sum() >= 2 else (every, None, math.nan)


def _check_prior(prior: Prior, t0_s: float) -> Prior:
    """``prior`` as float64 arrays, checked: finite, shapes (4,) and (4, 4), a
    symmetric positive-definite covariance, its time strictly before ``t0_s``."""
    t_p = float(prior.t_s)
    x = np.asarray(prior.x, dtype=np.float64)
    P = np.asarray(prior.P, dtype=np.float64)
    if x.shape != (4,) or P.shape != (4, 4):
        raise InvalidInput("prior", f"expected x (4,) and P (4, 4), got {x.shape} and "
                                    f"{P.shape}")
    if not (math.isfinite(t_p) and np.isfinite(x).all() and np.isfinite(P).all()):
        raise InvalidInput("prior", "must be finite")
    if not t_p < t0_s:
        raise InvalidInput("prior", f"its time {t_p!r} is not before the first "
                                    f"observation's {t0_s!r}")
    if not np.array_equal(P, P.T) or (np.linalg.eigvalsh(P) <= 0.0).any():
        raise InvalidInput("prior", "P must be symmetric positive definite")
    return Prior(t_p, x, P)


def smooth_track(t_s: npt.ArrayLike, z: npt.ArrayLike, R: npt.ArrayLike | None = None,
                 config: KalmanConfig | None = None, *,
                 scale: RobustScale | None = None, prior: Prior | None = None,
                 ) -> SpeedTrack:
    """Filter then RTS-smooth a whole track's inliers and return their speeds.

    Observations :func:`robust_inliers` rejects are left out: the result holds
    the times (and states) of the others only (all, with ``outlier_k`` None).

    Args:
        t_s: (T,) strictly increasing times (s).
        z: (T, 2) positions, east/north (m).
        R: (T, 2, 2) position covariances (m^2), or None for sigma_pos^2 I.
        config: filter parameters.
        scale: the robust residual scale of the track's part before these
            observations (a folded history), pooled into the outlier decisions.
        prior: the filtered state of the track's part before these observations
            (:attr:`pgg.grounding.fold.Folded.prior`), strictly before the first
            one: every smoothing pass starts from it instead of from the first
            observation with velocity 0. For the same inliers the smoothed states
            are then those of smoothing the whole track (both parts) up to the
            last observation given. None: start cold.

    Raises:
        InvalidInput: empty track, non-increasing times, NaN, bad shapes or a bad
            ``prior``.
    """
    cfg = config or KalmanConfig()
    t, zz = _check_track(t_s, z)
    if len(t) == 0:
        raise InvalidInput("t_s", "a track needs at least one observation")
    rr = _measurement_noise(None if R is None else np.asarray(R), len(t), cfg)
    seed = None if prior is None else _check_prior(prior, float(t[0]))
    use, done, quartile = _inliers(t, zz, rr, cfg, scale, seed)
    fp, xs_s = done or (_forward(t[use], zz[use], rr[use], cfg, seed), None)
    if xs_s is None:
        xs_s = smoother.smoothed_means(fp)
    Ps_s = smoother.smoothed_covariances(fp)
    speed, sigma = speed_kmh(xs_s, Ps_s)
    return SpeedTrack(t[use], xs_s, Ps_s, speed, sigma, use, quartile, fp.x, fp.P)
