"""Pixels + depth -> ENU/ECEF points with a per-observation 3x3 covariance.

Chain (DESIGN.md §2 step 3): pixel (u, v) and optical-frame depth z ->
point in the camera optical frame -> body (``body_from_camera``) -> ENU
(``world_from_body_rot``, ``body_pos_enu``) -> ECEF (``frame.to_ecef``).

Covariance, linearized (first order) per observation::

    J = d(point_cam)/d(u, v, z)                        (3, 3), with distortion
    C = diag(sigma_px^2, sigma_px^2, sigma_z^2)
    cov_enu = R J C J^T R^T + sigma_pos^2 I3 + sigma_yaw^2 j j^T

where ``R = world_from_camera``, ``sigma_z = z^2 sigma_disp / (fx B)`` for
stereo and ``sigma_depth_rel * z`` for LiDAR or a given depth, and
``j = [-r_n, r_e, 0]`` is the yaw lever arm, ``r`` = point - body origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo._checks import FloatArray, as_matrices, as_points, as_vector, first_bad
from pgg.geo.camera import CameraModel
from pgg.geo.frames import EnuFrame
from pgg.geo.transforms import Rigid, check_rotations

DepthSource = Literal["stereo", "lidar", "given"]
DEPTH_SOURCES: tuple[str, ...] = ("stereo", "lidar", "given")


def _world_from_camera(world_from_body_rot: npt.ArrayLike, body_from_camera: Rigid, n: int,
                       rot_index: npt.ArrayLike | None) -> tuple[FloatArray, FloatArray]:
    """The checked ENU-from-body rotations (N, 3, 3) of N detections and their
    ENU-from-camera rotations (N, 3, 3).

    With ``rot_index`` (N,), ``world_from_body_rot`` holds one rotation per pose
    (P, 3, 3) and detection i was taken from pose ``rot_index[i]``: a window's
    hundreds of detections share its tens of poses, so each pose's rotation is
    checked and composed with the mount once (each row's arithmetic is the same,
    so the values are the same to the bit).
    """
    field = "world_from_body_rot"
    if rot_index is None:
        r_wb = as_matrices(world_from_body_rot, field, n)
        check_rotations(r_wb, field)
        return r_wb, r_wb @ body_from_camera.rotation
    r_pose = np.asarray(world_from_body_rot, dtype=np.float64)
    if r_pose.ndim != 3 or r_pose.shape[1:] != (3, 3):
        raise InvalidInput(field, f"expected shape (P, 3, 3) with rot_index, got {r_pose.shape}")
    r_pose = as_matrices(r_pose, field, len(r_pose))
    check_rotations(r_pose, field)
    idx = np.asarray(rot_index)
    if idx.shape != (n,) or idx.dtype.kind not in "iu" or (
            n and not (int(idx.min()) >= 0 and int(idx.max()) < len(r_pose))):
        raise InvalidInput("rot_index", f"expected ({n},) integers in [0, {len(r_pose)}), got "
                                        f"{idx.dtype} {idx.shape}")
    return r_pose[idx], (r_pose @ body_from_camera.rotation)[idx]


@dataclass(frozen=True)
class ProjectedPoints:
    """N projected observations as parallel arrays (shapes are checked).

    Attributes:
        frame: the ENU frame of every ``*_enu`` array.
        point_enu: (N, 3) metres, the observed points.
        cov_enu: (N, 3, 3) m^2, their covariance in ENU axes.
        camera_enu: (N, 3) metres, the camera centres.
        ray_enu: (N, 3) unit viewing rays, camera -> point.
    """

    frame: EnuFrame
    point_enu: FloatArray
    cov_enu: FloatArray
    camera_enu: FloatArray
    ray_enu: FloatArray

    def __post_init__(self) -> None:
        n = self.point_enu.shape[0] if self.point_enu.ndim == 2 else -1
        expected = {"point_enu": (n, 3), "cov_enu": (n, 3, 3), "camera_enu": (n, 3),
                    "ray_enu": (n, 3)}
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if n < 0 or got != shape:
                raise InvalidInput(name, f"expected shape {shape}, got {got}")

    def __len__(self) -> int:
        return int(self.point_enu.shape[0])

    @property
    def point_ecef(self) -> FloatArray:
        """The points in ECEF (N, 3) metres."""
        return self.frame.to_ecef(self.point_enu)

    @property
    def cov_ecef(self) -> FloatArray:
        """The covariances in ECEF axes (N, 3, 3) m^2."""
        r = self.frame.rotation  # enu = r @ ecef
        result: FloatArray = r.T @ self.cov_enu @ r
        return result


def _sigma(value: float, field: str) -> float:
    if not math.isfinite(value) or value < 0.0:
        raise InvalidInput(field, f"must be a finite number >= 0, got {value}")
    return float(value)


def depth_sigma_m(camera: CameraModel, depth_m: FloatArray, depth_source: str,
                  sigma_disp_px: float = 0.5, sigma_depth_rel: float = 0.02) -> FloatArray:
    """1-sigma of the optical-frame depth (N,) metres for a depth source.

    Stereo: ``z^2 sigma_disp / (fx B)`` (disparity noise through ``z = fx B / d``);
    LiDAR or given depth: ``sigma_depth_rel * z``.
    """
    if depth_source == "stereo":
        if camera.stereo_baseline_m is None:
            raise InvalidInput("camera.stereo_baseline_m",
                               "required for depth_source='stereo' (mono camera given)")
        result: FloatArray = depth_m**2 * sigma_disp_px / (camera.fx_px * camera.stereo_baseline_m)
        return result
    if depth_source in ("lidar", "given"):
        return sigma_depth_rel * depth_m
    raise InvalidInput("depth_source",
                       f"must be one of {list(DEPTH_SOURCES)}, got {depth_source!r}")


def project_pixels(frame: EnuFrame, camera: CameraModel, body_from_camera: Rigid,
                   world_from_body_rot: npt.ArrayLike, body_pos_enu: npt.ArrayLike,
                   pixels: npt.ArrayLike, depth_m: npt.ArrayLike, *,
                   depth_source: DepthSource, sigma_pos_m: npt.ArrayLike,
                   sigma_yaw_rad: npt.ArrayLike, sigma_disp_px: float = 0.5,
                   sigma_px: float = 1.0, sigma_depth_rel: float = 0.02,
                   sigma_depth_m: npt.ArrayLike | None = None,
                   rot_index: npt.ArrayLike | None = None) -> ProjectedPoints:
    """Back-project N detections to ENU points with covariances.

    Args:
        frame: the ENU frame of ``body_pos_enu`` and of the result.
        camera: intrinsics (and stereo baseline for ``depth_source='stereo'``).
        body_from_camera: camera optical frame -> REP-103 body.
        world_from_body_rot: (N, 3, 3) or one (3, 3) ENU-from-body rotation.
        body_pos_enu: (N, 3) or (3,) body origin, metres.
        pixels: (N, 2) pixel (u, v) of each detection.
        depth_m: (N,) optical-frame z in metres (not the range along the ray), > 0.
        depth_source: ``'stereo'``, ``'lidar'`` or ``'given'``; picks the depth model.
        sigma_pos_m: (N,) or scalar 1-sigma body position per axis, metres.
        sigma_yaw_rad: (N,) or scalar 1-sigma yaw, radians.
        sigma_disp_px: stereo disparity 1-sigma, pixels; larger trusts far points less.
        sigma_px: pixel 1-sigma on u and v (detection centre jitter).
        sigma_depth_rel: relative depth 1-sigma for LiDAR or given depth.
        sigma_depth_m: (N,) per-detection depth 1-sigma in metres that overrides
            the depth model where finite (NaN: use the model); e.g. LiDAR points
            or a ground-plane intersection whose sigma the perception stage knows.
        rot_index: (N,) index of each detection's rotation in ``world_from_body_rot``,
            which is then (P, 3, 3), one per pose; None: one per detection (or one
            for all).

    Raises:
        InvalidInput: naming the field (and index) of a bad shape, NaN/inf,
            a depth <= 0, a negative sigma or an unknown depth source.
    """
    if depth_source not in DEPTH_SOURCES:
        raise InvalidInput("depth_source",
                           f"must be one of {list(DEPTH_SOURCES)}, got {depth_source!r}")
    sp = _sigma(sigma_px, "sigma_px")
    s_disp = _sigma(sigma_disp_px, "sigma_disp_px")
    s_rel = _sigma(sigma_depth_rel, "sigma_depth_rel")
    uv = as_points(pixels, "pixels", 2)
    n = uv.shape[0]
    z = as_vector(depth_m, "depth_m", n)
    if np.any(z <= 0.0):
        raise InvalidInput("depth_m", f"must be > 0 metres at index {first_bad(z <= 0.0)}")
    r_wb, r_wc = _world_from_camera(world_from_body_rot, body_from_camera, n, rot_index)
    pos = np.asarray(body_pos_enu, dtype=np.float64)
    pos = as_points(np.broadcast_to(pos, (n, 3)) if pos.shape == (3,) else pos, "body_pos_enu", 3)
    if pos.shape[0] != n:
        raise InvalidInput("body_pos_enu", f"expected shape ({n}, 3), got {pos.shape}")
    sig_pos = as_vector(sigma_pos_m, "sigma_pos_m", n)
    sig_yaw = as_vector(sigma_yaw_rad, "sigma_yaw_rad", n)
    for arr, name in ((sig_pos, "sigma_pos_m"), (sig_yaw, "sigma_yaw_rad")):
        if np.any(arr < 0.0):
            raise InvalidInput(name, f"must be >= 0 at index {first_bad(arr < 0.0)}")
    sigma_z = depth_sigma_m(camera, z, depth_source, s_disp, s_rel)
    if sigma_depth_m is not None:
        given = as_vector(np.where(np.isnan(np.asarray(sigma_depth_m, np.float64)), 1.0,
                                   sigma_depth_m), "sigma_depth_m", n)
        if np.any(given <= 0.0):
            raise InvalidInput("sigma_depth_m", f"must be > 0 metres at index "
                                                f"{first_bad(given <= 0.0)}")
        sigma_z = np.where(np.isnan(np.asarray(sigma_depth_m, np.float64)), sigma_z, given)

    xy = camera.undistort(uv)
    # d(x, y)/d(u, v) = inv(d distorted / d undistorted) @ diag(1/fx, 1/fy)
    dxy_duv = np.linalg.inv(camera.distortion_jacobian(xy)) / np.array(
        [camera.fx_px, camera.fy_px])[None, None, :]
    jac = np.zeros((n, 3, 3))  # rows: x, y, z of point_cam; columns: u, v, z
    jac[:, :2, :2] = z[:, None, None] * dxy_duv
    jac[:, :2, 2] = xy
    jac[:, 2, 2] = 1.0
    c_uvz = np.zeros((n, 3, 3))
    c_uvz[:, 0, 0] = c_uvz[:, 1, 1] = sp**2
    c_uvz[:, 2, 2] = sigma_z**2
    cov_cam = jac @ c_uvz @ np.swapaxes(jac, 1, 2)

    dirs = np.column_stack([xy, np.ones(n)])
    point_cam = z[:, None] * dirs
    camera_enu = pos + r_wb @ body_from_camera.translation
    point_enu = camera_enu + np.einsum("nij,nj->ni", r_wc, point_cam)
    ray_enu = np.einsum("nij,nj->ni", r_wc, dirs / np.linalg.norm(dirs, axis=1, keepdims=True))

    lever = point_enu - pos
    j_yaw = np.column_stack([-lever[:, 1], lever[:, 0], np.zeros(n)])
    cov = (r_wc @ cov_cam @ np.swapaxes(r_wc, 1, 2)
           + sig_pos[:, None, None] ** 2 * np.eye(3)
           + sig_yaw[:, None, None] ** 2 * (j_yaw[:, :, None] * j_yaw[:, None, :]))
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    return ProjectedPoints(frame, point_enu, cov, camera_enu, ray_enu)


def check_bboxes(bboxes_xyxy_px: npt.ArrayLike, camera: CameraModel) -> FloatArray:
    """Validate bounding boxes (N, 4) ``(x0, y0, x1, y1)`` pixels; return them as floats.

    Raises:
        InvalidInput: ``bbox_xyxy_px`` with NaN/inf, ``x1 <= x0`` or ``y1 <= y0``,
            or a box entirely outside the image; the reason names the index.
    """
    box = as_points(bboxes_xyxy_px, "bbox_xyxy_px", 4)
    inverted = (box[:, 2] <= box[:, 0]) | (box[:, 3] <= box[:, 1])
    if np.any(inverted):
        raise InvalidInput("bbox_xyxy_px", f"needs x1 > x0 and y1 > y0 at index "
                                           f"{first_bad(inverted)}")
    outside = ((box[:, 2] <= 0.0) | (box[:, 0] >= camera.width_px)
               | (box[:, 3] <= 0.0) | (box[:, 1] >= camera.height_px))
    if np.any(outside):
        raise InvalidInput("bbox_xyxy_px", f"lies entirely outside the {camera.width_px}x"
                                           f"{camera.height_px} image at index "
                                           f"{first_bad(outside)}")
    return box


def bearing_interval(camera: CameraModel, body_from_camera: Rigid,
                     world_from_body_rot: npt.ArrayLike,
                     bboxes_xyxy_px: npt.ArrayLike,
                     rot_index: npt.ArrayLike | None = None) -> FloatArray:
    """ENU azimuth interval (N, 2) ``[min, max]`` rad spanned by each bbox's width.

    The rays through the left and right edges at the bbox's vertical centre
    (edges clipped to the image) are rotated to ENU; azimuth is CCW from East.
    ``min`` lies in (-pi, pi] and ``max = min + width`` with ``0 <= width < 2 pi``,
    so an interval across the +-pi seam is not split. Independent of depth,
    hence reliable where stereo depth at 100-200 m is not.

    Args:
        camera: intrinsics.
        body_from_camera: camera optical frame -> body.
        world_from_body_rot: (N, 3, 3) or one (3, 3) ENU-from-body rotation.
        bboxes_xyxy_px: (N, 4) ``(x0, y0, x1, y1)`` pixels.
        rot_index: as for :func:`project_pixels` (the rotations are then also
            checked, once per pose).
    """
    box = check_bboxes(bboxes_xyxy_px, camera)
    n = box.shape[0]
    if rot_index is None:
        r_wc = (as_matrices(world_from_body_rot, "world_from_body_rot", n)
                @ body_from_camera.rotation)
    else:
        r_wc = _world_from_camera(world_from_body_rot, body_from_camera, n, rot_index)[1]
    yc = np.clip(0.5 * (box[:, 1] + box[:, 3]), 0.0, camera.height_px)
    x0 = np.clip(box[:, 0], 0.0, camera.width_px)
    x1 = np.clip(box[:, 2], 0.0, camera.width_px)
    rays = camera.ray(np.concatenate([np.column_stack([x0, yc]), np.column_stack([x1, yc])]))
    enu = np.einsum("nij,nj->ni", np.concatenate([r_wc, r_wc]), rays)
    az = np.arctan2(enu[:, 1], enu[:, 0])
    az_left, az_right = az[:n], az[n:]
    # Image left is CCW (larger azimuth) of image right for an upright camera;
    # for one rolled past 90 degrees the edges swap, so take the shorter arc.
    width = np.mod(az_left - az_right, 2.0 * np.pi)
    swap = width > np.pi
    lo = np.where(swap, az_left, az_right)
    width = np.where(swap, 2.0 * np.pi - width, width)
    return np.column_stack([lo, lo + width])
