"""Constant-velocity Kalman filter on image boxes, vectorized over tracks.

State ``x = [cx, cy, a, h, vcx, vcy, va, vh]`` (px, px, w/h, px and their changes
per frame), as in ByteTrack / DeepSORT. Noise scales with the box height ``h``:
position sigma ``h / 20``, velocity sigma ``h / 160`` (per frame), aspect sigma
fixed. :func:`initiate`, :func:`predict` and :func:`update` take and return
arrays of K tracks (``x (K, 8)``, ``P (K, 8, 8)``); nothing is mutated in place.

F couples each coordinate only with its own velocity, and Q, R and the initial
covariance are diagonal, so P never correlates two coordinates: it is four 2 x 2
blocks ``[[p_pos, p_cross], [p_cross, p_vel]]``, one per coordinate, and the
filter is four scalar filters. The ``*_packed`` functions, which the tracker runs
on every frame, work on that form: one (K, 20) row per track,
``[x (8), p_pos (4), p_cross (4), p_vel (4)]`` (:func:`pack`), where a predict is
one matrix product and an update is element-wise (no 8 x 8 products, no solves;
for a handful of tracks numpy's per-call overhead is the whole cost).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Sigma of position per unit of box height (the reference's 1/20).
STD_WEIGHT_POSITION = 1.0 / 20.0
#: Sigma of velocity per frame per unit of box height (the reference's 1/160).
STD_WEIGHT_VELOCITY = 1.0 / 160.0
#: F: position += velocity (one frame).
F = np.eye(8)
F[np.arange(4), np.arange(4) + 4] = 1.0

#: Width of a packed row: x (8) and the three 4-vectors of P's blocks.
PACKED = 20
#: (row, column) of P for the packed entries 8..19: p_pos, p_cross, p_vel.
_ROWS = np.array([0, 1, 2, 3, 0, 1, 2, 3, 4, 5, 6, 7])
_COLS = np.array([0, 1, 2, 3, 4, 5, 6, 7, 4, 5, 6, 7])
_FLAT, _FLAT_T = _ROWS * 8 + _COLS, _COLS * 8 + _ROWS  # the same, in P.reshape(K, 64)
_POS, _CROSS, _VEL = slice(8, 12), slice(12, 16), slice(16, 20)

_WP2, _WV2 = STD_WEIGHT_POSITION ** 2, STD_WEIGHT_VELOCITY ** 2
_ONE_H = np.array([1.0, 1.0, 0.0, 1.0])  # the coordinates whose sigma scales with h
#: Process noise added to P's packed entries, ``h^2 * _Q_H + _Q_C``: position sigma
#: h / 20 (aspect 1e-2), velocity sigma h / 160 (aspect change 1e-5), no cross term.
_Q_H = np.r_[np.zeros(8), _WP2 * _ONE_H, np.zeros(4), _WV2 * _ONE_H]
_Q_C = np.r_[np.zeros(8), 0.0, 0.0, 1e-2 ** 2, 0.0, np.zeros(4), 0.0, 0.0, 1e-5 ** 2, 0.0]
#: Measurement noise ``h^2 * _R_H + _R_C`` (h predicted): sigma h / 20, aspect 0.1.
_R_H = _WP2 * _ONE_H
_R_C = np.array([0.0, 0.0, 1e-1 ** 2, 0.0])
#: Initial P: the reference's doubled position sigma (2 h / 20) and tenfold velocity
#: sigma (10 h / 160), a wide prior on speed; aspect sigmas as in Q.
_P0_H = np.r_[4 * _WP2 * _ONE_H, np.zeros(4), 100 * _WV2 * _ONE_H]
_P0_C = _Q_C[8:]
#: One frame of motion on a packed row, ``row @ _MOTION``: ``x' = F x`` and, per
#: block, ``p_pos' = p_pos + 2 p_cross + p_vel``, ``p_cross' = p_cross + p_vel``.
_MOTION = np.zeros((PACKED, PACKED))
_MOTION[:8, :8] = F.T
for _j in range(4):
    _p, _c, _v = 8 + _j, 12 + _j, 16 + _j
    _MOTION[_p, _p] = _MOTION[_c, _c] = _MOTION[_v, _v] = 1.0
    _MOTION[_c, _p], _MOTION[_v, _p], _MOTION[_v, _c] = 2.0, 1.0, 1.0
#: ``xyxy @ _TO_CWH``: centre, width and height from the corners.
_TO_CWH = np.array([[0.5, 0.0, -1.0, 0.0], [0.0, 0.5, 0.0, -1.0],
                    [0.5, 0.0, 1.0, 0.0], [0.0, 0.5, 0.0, 1.0]])
#: ``xyah @ _TO_XYXY`` once ``a`` is replaced by ``w = a h``: corners from centre and size.
_TO_XYXY = np.array([[1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 1.0],
                     [-0.5, 0.0, 0.5, 0.0], [0.0, -0.5, 0.0, 0.5]])


def xyxy_to_xyah(boxes: FloatArray) -> FloatArray:
    """(N, 4) corners ``x1, y1, x2, y2`` -> (N, 4) ``cx, cy, w/h, h`` (px)."""
    out: FloatArray = boxes @ _TO_CWH  # cx, cy, w, h
    out[:, 2] /= out[:, 3]
    return out


def xyah_to_xyxy(xyah: FloatArray) -> FloatArray:
    """Inverse of :func:`xyxy_to_xyah`: (N, >= 4) -> (N, 4), from the first 4 columns."""
    cwh = xyah[:, :4].copy()
    cwh[:, 2] *= cwh[:, 3]
    out: FloatArray = cwh @ _TO_XYXY
    return out


def pack(x: FloatArray, P: FloatArray) -> FloatArray:
    """``x (K, 8)``, block-diagonal ``P (K, 8, 8)`` -> packed rows (K, 20).

    Entries of P outside the per-coordinate blocks (zero for every P this filter
    produces) are not kept.
    """
    out = np.empty((len(x), PACKED))
    out[:, :8] = x
    out[:, 8:] = P.reshape(len(P), 64).take(_FLAT, axis=1)
    return out


def unpack(rows: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Packed rows (K, 20) -> ``x (K, 8)``, ``P (K, 8, 8)`` (exactly symmetric)."""
    P = np.zeros((len(rows), 64))
    P[:, _FLAT] = rows[:, 8:]
    P[:, _FLAT_T] = rows[:, 8:]
    return rows[:, :8].copy(), P.reshape(len(rows), 8, 8)


def _h2(x: FloatArray) -> FloatArray:
    """(K, 1) squared box heights, to scale the per-unit-height variances."""
    h = x[:, 3]
    out: FloatArray = (h * h)[:, None]
    return out


def initiate_packed(z: FloatArray) -> FloatArray:
    """Packed rows of new tracks from measurements ``z (K, 4)`` (xyah): zero velocity."""
    out = np.zeros((len(z), PACKED))
    out[:, :4] = z
    out[:, 8:] = _h2(z) * _P0_H + _P0_C
    return out


def predict_packed(rows: FloatArray) -> FloatArray:
    """One frame ahead on packed rows: ``x' = F x``, ``P' = F P F^T + Q(h)``."""
    out: FloatArray = rows @ _MOTION + (_h2(rows) * _Q_H + _Q_C)
    return out


def update_packed(rows: FloatArray, z: FloatArray) -> FloatArray:
    """Fold measurements ``z (K, 4)`` (xyah) into packed rows, one per track.

    Per coordinate (H picks the position): innovation variance ``s = p_pos + r``,
    gain ``k = [p_pos, p_cross] / s``, ``x += k y``, ``P -= k [p_pos, p_cross]``.
    Measurement noise r scales with the predicted height (sigma ``h / 20`` for
    centre and height, 0.1 for the aspect ratio).
    """
    k = len(rows)
    pp_pc = rows[:, 8:16].reshape(k, 2, 4)  # [p_pos; p_cross]
    gain = pp_pc / (rows[:, _POS] + (_h2(rows) * _R_H + _R_C))[:, None, :]  # (K, 2, 4)
    y = (z - rows[:, :4])[:, None, :]
    out = np.empty_like(rows)
    out[:, :8] = (rows[:, :8].reshape(k, 2, 4) + gain * y).reshape(k, 8)
    out[:, 8:16] = (pp_pc - gain[:, :1] * pp_pc).reshape(k, 8)  # p_pos, p_cross
    out[:, _VEL] = rows[:, _VEL] - gain[:, 1] * rows[:, _CROSS]
    return out


def initiate(z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """New tracks from measurements ``z (K, 4)`` (xyah): zero velocity, wide velocity prior."""
    return unpack(initiate_packed(z))


def predict(x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray]:
    """One frame ahead: ``x' = F x``, ``P' = F P F^T + Q(h)``."""
    return unpack(predict_packed(pack(x, P)))


def update(x: FloatArray, P: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Fold measurements ``z (K, 4)`` (xyah) into ``(x, P)``, one per track.

    Measurement noise R scales with the predicted height (sigma ``h / 20`` for
    centre and height, 0.1 for the aspect ratio).
    """
    return unpack(update_packed(pack(x, P), z))
