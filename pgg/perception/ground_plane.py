"""Depth from a flat-ground assumption, for a mono camera with no depth at all.

An object that stands on the ground (a person, a bin, a car) touches it at
the bottom centre of its box. The ray through that pixel (undistorted),
turned into the body frame and levelled by the body's roll and pitch (yaw
does not matter for a flat, level ground), meets the ground plane at the
foot point. Frames: optical (x right, y down, z forward) -> body (REP-103,
x forward, y left, z up) -> "level": the body frame rotated by
``Ry(pitch) Rx(roll)`` (see :mod:`pgg.geo.rotations`), z up along gravity,
origin at the body origin. The ground is the plane ``z_level = -body_height_m``,
so the camera's height above it is ``body_height_m + z_level(camera)``.

The result is pgg's ``depth_m``: z along the optical axis (not the slant
range). The perception stage sends the contact pixel along as the detection's
``point_px``, so the projection places the object at the foot point itself;
a projection of the box *centre* at that z-depth would lie (nearly) above it
for an upright camera, but shift horizontally for a strongly pitched one.

Uncertainty: first order, by a central-difference Jacobian of z with respect
to the pixel (u, v), each with ``sigma_px``, and the roll and pitch, each
with ``sigma_attitude_rad``, all independent. Near the horizon z grows like
``1 / angle`` and the first-order sigma underestimates; ``max_range_m`` cuts
that regime off.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo._checks import FloatArray, as_points, as_vector
from pgg.geo.camera import CameraModel
from pgg.geo.rotations import rpy_to_matrix
from pgg.geo.transforms import Rigid

_STEP_PX = 1.0e-2  # central-difference steps: far below the noise, far above round-off
_STEP_RAD = 1.0e-5
_MIN_DOWN = 1.0e-9  # |downward ray component| below this: parallel to the ground


def _z_depth(camera: CameraModel, body_from_camera: Rigid, roll: FloatArray,
             pitch: FloatArray, uv: FloatArray, body_height_m: float,
             max_range_m: float) -> FloatArray:
    """Ground z-depth (N,) for N pixels and attitudes; NaN where the ray misses."""
    rays = camera.ray(uv)  # (N, 3) unit, optical frame
    level_from_body = rpy_to_matrix(roll, pitch, np.zeros_like(roll))  # (N, 3, 3)
    d = np.einsum("nij,nj->ni", level_from_body, rays @ body_from_camera.rotation.T)
    origin = level_from_body @ body_from_camera.translation  # (N, 3)
    height = body_height_m + origin[:, 2]
    down = -d[:, 2]
    hits = (down > _MIN_DOWN) & (height > 0.0)
    slant = np.where(hits, height / np.where(hits, down, 1.0), np.nan)
    slant[slant > max_range_m] = np.nan
    result: FloatArray = slant * rays[:, 2]
    return result


def ground_depth(camera: CameraModel, body_from_camera: Rigid, roll_rad: npt.ArrayLike,
                 pitch_rad: npt.ArrayLike, pixels: npt.ArrayLike, *,
                 body_height_m: float = 0.0, sigma_px: float = 2.0,
                 sigma_attitude_rad: float = 0.01, max_range_m: float = 80.0
                 ) -> tuple[FloatArray, FloatArray]:
    """z-depth of ground contact pixels under a flat-ground model, with its 1-sigma.

    Args:
        camera: intrinsics and distortion.
        body_from_camera: camera (optical) -> body transform.
        roll_rad, pitch_rad: body attitude (REP-103, pitch positive nose down),
            a scalar or one per pixel (N,).
        pixels: (N, 2) ``(u, v)``, normally each box's bottom centre
            ``((x0 + x1) / 2, y1)``.
        body_height_m: height of the body origin above the ground, metres (0 when
            the body frame sits on the ground, as for a wheeled robot's base_footprint).
        sigma_px: 1-sigma of the contact pixel in u and in v (>= 0); a box's
            bottom edge is rarely better than a few pixels.
        sigma_attitude_rad: 1-sigma of roll and of pitch (>= 0); at long range
            this dominates (``dz / dpitch ~ z^2 / h``).
        max_range_m: contact points farther than this along the ray (slant range,
            metres, > 0) give NaN: near the horizon the model is useless.

    Returns:
        ``(z_m, sigma_z_m)``, both (N,) float64; NaN in both where the ray does
        not meet the ground ahead of the camera (at or above the horizon, camera
        not above the ground), beyond ``max_range_m``, or where the derivative
        cannot be evaluated so close to those limits.

    Raises:
        InvalidInput: pixels not (N, 2) finite or outside the lens's invertible
            range, attitudes of the wrong length, parameters out of range.
    """
    uv = as_points(pixels, "pixels", 2)
    n = uv.shape[0]
    roll = as_vector(roll_rad, "roll_rad", n)
    pitch = as_vector(pitch_rad, "pitch_rad", n)
    for name, value, low in (("sigma_px", sigma_px, 0.0),
                             ("sigma_attitude_rad", sigma_attitude_rad, 0.0)):
        if not (math.isfinite(value) and value >= low):
            raise InvalidInput(name, f"must be finite and >= 0, got {value!r}")
    if not (math.isfinite(max_range_m) and max_range_m > 0.0):
        raise InvalidInput("max_range_m", f"must be > 0 metres, got {max_range_m!r}")
    if not math.isfinite(body_height_m):
        raise InvalidInput("body_height_m", "must be finite")
    if n == 0:
        return np.zeros(0), np.zeros(0)
    # Evaluate the nominal point and 8 perturbed copies in one batch:
    # rows [0] nominal, then +/- steps for u, v, roll, pitch.
    steps = np.array([_STEP_PX, _STEP_PX, _STEP_RAD, _STEP_RAD])
    delta = np.zeros((9, 4))
    for j in range(4):
        delta[1 + 2 * j, j] = steps[j]
        delta[2 + 2 * j, j] = -steps[j]
    params = np.column_stack([uv, roll, pitch])[None, :, :] + delta[:, None, :]  # (9, N, 4)
    flat = params.reshape(-1, 4)
    z_all = _z_depth(camera, body_from_camera, flat[:, 2], flat[:, 3], flat[:, :2],
                     float(body_height_m), float(max_range_m)).reshape(9, n)
    z = z_all[0]
    jac = (z_all[1::2] - z_all[2::2]) / (2.0 * steps[:, None])  # (4, N)
    sig = np.array([sigma_px, sigma_px, sigma_attitude_rad, sigma_attitude_rad])
    sigma_z = np.sqrt(np.sum((jac * sig[:, None]) ** 2, axis=0))
    bad = ~(np.isfinite(z) & np.isfinite(sigma_z))
    z[bad] = np.nan
    sigma_z[bad] = np.nan
    return z, sigma_z
