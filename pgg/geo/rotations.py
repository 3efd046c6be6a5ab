"""Rotations: quaternions (x, y, z, w), matrices, roll/pitch/yaw, rotation vectors, slerp.

Conventions (DESIGN.md §6): world = ENU, body = REP-103 (x forward, y left,
z up). Attitude matrices are ``world_from_body``: ``v_enu = R @ v_body``.
Yaw is counter-clockwise from East about the world z axis, pitch about body y
(positive pitches the nose *down*, as REP-103's right-handed y-left axis
implies), roll about body x; ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``. All
functions are batched over a leading axis N; angles in radians.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo._checks import FloatArray, as_points, as_vector, first_bad

_EPS_NORM = 1.0e-9


def normalize_quaternions(quat_xyzw: npt.ArrayLike, field: str = "rotation_xyzw") -> FloatArray:
    """Return unit quaternions (N, 4), (x, y, z, w) with w >= 0.

    Raises:
        InvalidInput: naming ``field`` for a wrong shape, NaN/inf or a zero norm.
    """
    q = as_points(quat_xyzw, field, 4)
    norm = np.linalg.norm(q, axis=1)
    if np.any(norm < _EPS_NORM):
        index = first_bad(norm < _EPS_NORM)
        raise InvalidInput(field, f"quaternion has zero norm at index {index}")
    q = q / norm[:, None]
    sign = np.where(q[:, 3] < 0.0, -1.0, 1.0)
    result: FloatArray = q * sign[:, None]
    return result


def quat_to_matrix(quat_xyzw: npt.ArrayLike, field: str = "rotation_xyzw") -> FloatArray:
    """Quaternions (N, 4) (x, y, z, w), normalized here, -> rotation matrices (N, 3, 3)."""
    q = normalize_quaternions(quat_xyzw, field)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[:, 0, 1] = 2.0 * (x * y - z * w)
    r[:, 0, 2] = 2.0 * (x * z + y * w)
    r[:, 1, 0] = 2.0 * (x * y + z * w)
    r[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[:, 1, 2] = 2.0 * (y * z - x * w)
    r[:, 2, 0] = 2.0 * (x * z - y * w)
    r[:, 2, 1] = 2.0 * (y * z + x * w)
    r[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


def _as_rotations(matrix: npt.ArrayLike, field: str) -> FloatArray:
    r = np.asarray(matrix, dtype=np.float64)
    if r.shape == (3, 3):
        r = r[None]
    if r.ndim != 3 or r.shape[1:] != (3, 3):
        raise InvalidInput(field, f"expected shape (N, 3, 3), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise InvalidInput(field, "must be finite, got NaN or inf")
    return r


def matrix_to_quat(matrix: npt.ArrayLike, field: str = "rotation") -> FloatArray:
    """Rotation matrices (N, 3, 3) -> unit quaternions (N, 4) (x, y, z, w), w >= 0.

    Uses the largest-pivot (Shepperd) branch per matrix for numerical stability.
    """
    r = _as_rotations(matrix, field)
    n = r.shape[0]
    tr = np.trace(r, axis1=1, axis2=2)
    diag = np.stack([r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    # Pivot 3 = w is largest; 0..2 = x, y, z is largest.
    pivot = np.argmax(np.column_stack([diag, tr]), axis=1)
    q = np.empty((n, 4))
    m = pivot == 3
    s = np.sqrt(np.maximum(1.0 + tr[m], 0.0)) * 2.0
    q[m] = np.column_stack([(r[m, 2, 1] - r[m, 1, 2]) / s, (r[m, 0, 2] - r[m, 2, 0]) / s,
                            (r[m, 1, 0] - r[m, 0, 1]) / s, 0.25 * s])
    for i in range(3):  # three fixed branches, vectorized over N within each
        j, k = (i + 1) % 3, (i + 2) % 3
        m = pivot == i
        s = np.sqrt(np.maximum(1.0 + r[m, i, i] - r[m, j, j] - r[m, k, k], 0.0)) * 2.0
        q[m, i] = 0.25 * s
        q[m, j] = (r[m, j, i] + r[m, i, j]) / s
        q[m, k] = (r[m, k, i] + r[m, i, k]) / s
        q[m, 3] = (r[m, k, j] - r[m, j, k]) / s
    return normalize_quaternions(q, field)


def rpy_to_matrix(roll_rad: npt.ArrayLike, pitch_rad: npt.ArrayLike,
                  yaw_rad: npt.ArrayLike) -> FloatArray:
    """Roll, pitch, yaw (N,) rad -> world_from_body (N, 3, 3) = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = as_vector(roll_rad, "roll_rad")
    pitch = as_vector(pitch_rad, "pitch_rad")
    yaw = as_vector(yaw_rad, "yaw_rad")
    try:
        roll, pitch, yaw = np.broadcast_arrays(roll, pitch, yaw)
    except ValueError as exc:
        raise InvalidInput("yaw_rad", f"roll/pitch/yaw lengths differ: {roll.shape}, "
                           f"{pitch.shape}, {yaw.shape}") from exc
    n = yaw.shape[0]
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r = np.empty((n, 3, 3))
    r[:, 0, 0] = cy * cp
    r[:, 0, 1] = cy * sp * sr - sy * cr
    r[:, 0, 2] = cy * sp * cr + sy * sr
    r[:, 1, 0] = sy * cp
    r[:, 1, 1] = sy * sp * sr + cy * cr
    r[:, 1, 2] = sy * sp * cr - cy * sr
    r[:, 2, 0] = -sp
    r[:, 2, 1] = cp * sr
    r[:, 2, 2] = cp * cr
    return r


def matrix_to_rpy(matrix: npt.ArrayLike) -> FloatArray:
    """world_from_body (N, 3, 3) -> (N, 3) columns roll, pitch, yaw in rad.

    Pitch lies in [-pi/2, pi/2]; at gimbal lock (|pitch| = pi/2) roll is set to 0.
    """
    r = _as_rotations(matrix, "rotation")
    pitch = np.arcsin(np.clip(-r[:, 2, 0], -1.0, 1.0))
    lock = np.abs(r[:, 2, 0]) > 1.0 - 1.0e-12
    roll = np.where(lock, 0.0, np.arctan2(r[:, 2, 1], r[:, 2, 2]))
    yaw = np.where(lock, np.arctan2(-r[:, 0, 1], r[:, 1, 1]), np.arctan2(r[:, 1, 0], r[:, 0, 0]))
    return np.column_stack([roll, pitch, yaw])


def rotvec_to_matrix(rotvec: npt.ArrayLike, field: str = "rotvec") -> FloatArray:
    """Axis-angle vectors (N, 3), angle = norm in rad -> matrices (N, 3, 3) (Rodrigues)."""
    v = as_points(rotvec, field, 3)
    theta = np.linalg.norm(v, axis=1)
    small = theta < 1.0e-8
    safe = np.where(small, 1.0, theta)
    # sin(t)/t and (1-cos t)/t^2, with Taylor series near zero.
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = np.zeros((v.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    result: FloatArray = np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)
    return result


def slerp(q0_xyzw: npt.ArrayLike, q1_xyzw: npt.ArrayLike, t: npt.ArrayLike) -> FloatArray:
    """Spherical linear interpolation between quaternion pairs, shortest arc.

    Args:
        q0_xyzw: start quaternions (N, 4); normalized here.
        q1_xyzw: end quaternions (N, 4).
        t: fractions (N,) (or a scalar), 0 -> q0, 1 -> q1.

    Returns:
        Unit quaternions (N, 4), w >= 0.
    """
    q0 = normalize_quaternions(q0_xyzw, "q0_xyzw")
    q1 = normalize_quaternions(q1_xyzw, "q1_xyzw")
    if q0.shape != q1.shape:
        raise InvalidInput("q1_xyzw", f"expected shape {q0.shape}, got {q1.shape}")
    frac = as_vector(t, "t", q0.shape[0])
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0.0, -q1, q1)  # q and -q are one rotation: take the short arc
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_t = np.sin(theta)
    near = sin_t < 1.0e-9
    safe = np.where(near, 1.0, sin_t)
    w0 = np.where(near, 1.0 - frac, np.sin((1.0 - frac) * theta) / safe)
    w1 = np.where(near, frac, np.sin(frac * theta) / safe)
    return normalize_quaternions(w0[:, None] * q0 + w1[:, None] * q1, "slerp")
