"""Constant-velocity Kalman filter on image boxes, vectorized over tracks.

State ``x = [cx, cy, a, h, vcx, vcy, va, vh]`` (px, px, w/h, px and their changes
per frame), as in ByteTrack / DeepSORT. Noise scales with the box height ``h``:
position sigma ``h / 20``, velocity sigma ``h / 160`` (per frame), aspect sigma
fixed. Every function takes and returns arrays of K tracks (``x (K, 8)``,
``P (K, 8, 8)``); nothing is mutated in place.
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
#: H: the detector measures (cx, cy, a, h), not their velocities.
_MEAS = np.arange(4)


def xyxy_to_xyah(boxes: FloatArray) -> FloatArray:
    """(N, 4) corners ``x1, y1, x2, y2`` -> (N, 4) ``cx, cy, w/h, h`` (px)."""
    w = boxes[:, 2] - boxes[:, 0]
    h = boxes[:, 3] - boxes[:, 1]
    return np.stack([boxes[:, 0] + 0.5 * w, boxes[:, 1] + 0.5 * h, w / h, h], axis=1)


def xyah_to_xyxy(xyah: FloatArray) -> FloatArray:
    """Inverse of :func:`xyxy_to_xyah`, (N, 4) -> (N, 4)."""
    w = xyah[:, 2] * xyah[:, 3]
    h = xyah[:, 3]
    x1 = xyah[:, 0] - 0.5 * w
    y1 = xyah[:, 1] - 0.5 * h
    return np.stack([x1, y1, x1 + w, y1 + h], axis=1)


def _diag(std: FloatArray) -> FloatArray:
    """(K, n) sigmas -> (K, n, n) diagonal covariances."""
    out = np.zeros((*std.shape, std.shape[1]))
    idx = np.arange(std.shape[1])
    out[:, idx, idx] = std ** 2
    return out


def initiate(z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """New tracks from measurements ``z (K, 4)`` (xyah): zero velocity, wide velocity prior."""
    h = z[:, 3]
    x = np.concatenate([z, np.zeros_like(z)], axis=1)
    wp, wv = 2.0 * STD_WEIGHT_POSITION * h, 10.0 * STD_WEIGHT_VELOCITY * h
    std = np.stack([wp, wp, np.full_like(h, 1e-2), wp,
                    wv, wv, np.full_like(h, 1e-5), wv], axis=1)
    return x, _diag(std)


def predict(x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray]:
    """One frame ahead: ``x' = F x``, ``P' = F P F^T + Q(h)``."""
    h = x[:, 3]
    wp, wv = STD_WEIGHT_POSITION * h, STD_WEIGHT_VELOCITY * h
    std = np.stack([wp, wp, np.full_like(h, 1e-2), wp,
                    wv, wv, np.full_like(h, 1e-5), wv], axis=1)
    x_p = x @ F.T
    P_p = F @ P @ F.T + _diag(std)
    return x_p, P_p


def update(x: FloatArray, P: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Fold measurements ``z (K, 4)`` (xyah) into ``(x, P)``, one per track.

    Measurement noise R scales with the predicted height (sigma ``h / 20`` for
    centre and height, 0.1 for the aspect ratio).
    """
    h = x[:, 3]
    wp = STD_WEIGHT_POSITION * h
    R = _diag(np.stack([wp, wp, np.full_like(h, 1e-1), wp], axis=1))
    S = P[:, :4, :4] + R  # H P H^T + R
    PHt = P[:, :, _MEAS]  # P H^T, (K, 8, 4)
    # K = P H^T S^-1; S is symmetric, so solve S K^T = (P H^T)^T
    gain = np.linalg.solve(S, PHt.transpose(0, 2, 1)).transpose(0, 2, 1)
    y = z - x[:, :4]
    x_u = x + np.einsum("kij,kj->ki", gain, y)
    P_u = P - gain @ S @ gain.transpose(0, 2, 1)
    return x_u, P_u
