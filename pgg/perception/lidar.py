"""LiDAR point clouds -> sparse depth maps registered to the camera, and depth per box.

Frames: points arrive in the LiDAR frame (the body frame when
``body_from_lidar`` is None), REP-103 body x forward, y left, z up; the depth
map is z along the camera's optical axis (optical frame x right, y down,
z forward), metres, float32, NaN where no point landed, exactly like the
stereo and depth-image maps of :mod:`pgg.perception.depth`.

A point lands on the pixel nearest its distorted projection (pixel centres
at integer coordinates, OpenCV convention); where several land on one pixel
the nearest wins (z-buffer). A LiDAR is much sparser than the image, so
``splat_px`` may paint each point over a disc of that radius, again nearest
wins: a crude densification that widens foreground edges by the radius.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo.camera import CameraModel
from pgg.geo.transforms import Rigid
from pgg.perception.depth import CORE_FRACTION
from pgg.perception.hog import as_boxes

Float32Array = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]

#: 1-sigma range noise of a typical automotive / robotics LiDAR, metres
#: (Velodyne VLP-16 and Ouster OS1 data sheets state +-3 cm).
LIDAR_RANGE_SIGMA_M = 0.03
_MAD_TO_SIGMA = 1.4826  # sigma of a normal distribution = 1.4826 * MAD
_FOV_MARGIN = 1.05  # a point may lie this much beyond the image's normalized radius


def lidar_points(points_xyz_f32: bytes | npt.ArrayLike,
                 field: str = "points_xyz_f32") -> FloatArray:
    """Decode a point cloud to finite (N, 3) float64 metres.

    Args:
        points_xyz_f32: little-endian float32 ``(x, y, z)`` triples as bytes
            (the wire format of ``LidarScan``), or an (N, 3) array.
        field: name used in errors, e.g. ``frames[3].lidar.points_xyz_f32``.

    Returns:
        The points; NaN / inf points (a driver's "no return") are dropped.

    Raises:
        InvalidInput: naming ``field``, for a byte length that is not a multiple
            of 12 or an array that is not (N, 3) numeric.
    """
    if isinstance(points_xyz_f32, bytes | bytearray | memoryview):
        raw = bytes(points_xyz_f32)
        if len(raw) % 12:
            raise InvalidInput(field, f"{len(raw)} bytes is not a whole number of float32 "
                                      "(x, y, z) points (12 bytes each)")
        pts = np.frombuffer(raw, dtype="<f4").reshape(-1, 3).astype(np.float64)
    else:
        try:
            pts = np.asarray(points_xyz_f32, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(field, "must be numeric, shape (N, 3)") from exc
        if pts.size == 0:
            pts = pts.reshape(0, 3)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InvalidInput(field, f"expected shape (N, 3), got {pts.shape}")
    result: FloatArray = pts[np.isfinite(pts).all(axis=1)]
    return result


def _normalized_radius_limit(camera: CameraModel) -> float:
    """Largest undistorted normalized radius that still falls on the image (+ margin).

    Beyond the lens's field of view the distortion polynomial can fold points
    from far outside back onto the image; points past this radius are dropped.
    """
    corners = np.array([[0.0, 0.0], [camera.width_px, 0.0], [0.0, camera.height_px],
                        [camera.width_px, camera.height_px]])
    try:
        xy = camera.undistort(corners)
    except InvalidInput:  # corners outside the invertible range: use the pinhole radius
        xy = (corners - [camera.cx_px, camera.cy_px]) / [camera.fx_px, camera.fy_px]
    return float(np.max(np.hypot(xy[:, 0], xy[:, 1]))) * _FOV_MARGIN


def lidar_depth_map(points_xyz_f32: bytes | npt.ArrayLike, camera: CameraModel,
                    body_from_camera: Rigid, body_from_lidar: Rigid | None = None, *,
                    min_z_m: float = 0.1, splat_px: int = 0,
                    field: str = "points_xyz_f32") -> Float32Array:
    """Project a point cloud into the camera: (H, W) float32 z-depth metres, NaN = no point.

    Args:
        points_xyz_f32: bytes or (N, 3) metres in the LiDAR frame (see :func:`lidar_points`).
        camera: intrinsics and distortion; fixes H and W.
        body_from_camera: camera (optical) -> body transform.
        body_from_lidar: LiDAR -> body transform; None: the points are in the body frame.
        min_z_m: points with optical z at or below this (metres) are dropped: behind
            the camera, or too near for the projection to be meaningful.
        splat_px: paint each point over a disc of this radius in pixels (0 = one
            pixel); nearest wins. Larger fills more of a sparse scan but bleeds
            foreground depth over background at edges.
        field: name of the points in errors.

    Returns:
        Depth map (camera.height_px, camera.width_px), float32.

    Raises:
        InvalidInput: malformed points (naming ``field``), or ``min_z_m`` /
            ``splat_px`` out of range.
    """
    if not (math.isfinite(min_z_m) and min_z_m > 0.0):
        raise InvalidInput("min_z_m", f"must be > 0 metres, got {min_z_m!r}")
    if isinstance(splat_px, bool) or int(splat_px) != splat_px or not 0 <= splat_px <= 50:
        raise InvalidInput("splat_px", f"must be a whole number in [0, 50], got {splat_px!r}")
    pts = lidar_points(points_xyz_f32, field)
    camera_from_lidar = body_from_camera.inverse()
    if body_from_lidar is not None:
        camera_from_lidar = camera_from_lidar.compose(body_from_lidar)
    height, width = int(camera.height_px), int(camera.width_px)
    depth = np.full(height * width, np.inf, dtype=np.float32)
    if pts.shape[0]:
        cam = pts @ camera_from_lidar.rotation.T + camera_from_lidar.translation
        cam = cam[cam[:, 2] > min_z_m]
        xy = cam[:, :2] / cam[:, 2:3]
        cam = cam[np.hypot(xy[:, 0], xy[:, 1]) <= _normalized_radius_limit(camera)]
    else:
        cam = pts
    if cam.shape[0]:
        uv = camera.project(cam)
        col = np.rint(uv[:, 0])
        row = np.rint(uv[:, 1])
        on = (col >= 0) & (col < width) & (row >= 0) & (row < height)
        flat = row[on].astype(np.intp) * width + col[on].astype(np.intp)
        np.minimum.at(depth, flat, cam[on, 2].astype(np.float32))
    dmap = depth.reshape(height, width)
    if splat_px > 0:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * splat_px + 1, 2 * splat_px + 1))
        # Grey erosion is a minimum filter: every pixel takes the nearest point of the disc.
        dmap = np.asarray(cv2.erode(dmap, disc, borderType=cv2.BORDER_CONSTANT,
                                    borderValue=float("inf")), dtype=np.float32)
    dmap[~np.isfinite(dmap)] = np.nan
    return dmap


def sparse_box_depth(depth_map: npt.ArrayLike, boxes_xyxy: npt.ArrayLike, *,
                     min_points: int = 3, range_sigma_m: float = LIDAR_RANGE_SIGMA_M
                     ) -> tuple[FloatArray, FloatArray]:
    """Median depth of the valid points in each box's core, with its 1-sigma.

    The core is :func:`pgg.perception.depth.box_depth`'s: the central 50 % of
    the box per side, the pixels whose centres lie in it, clipped to the image
    (without box_depth's nearest-pixel fallback: a core too small to hold a
    pixel centre holds no point).

    ``sigma = sqrt(range_sigma_m^2 + (1.4826 * MAD)^2)``: the sensor's range
    noise plus the spread of the points in the core (MAD scaled to a normal
    sigma). The spread term is deliberately conservative: it counts the
    object's own depth extent and any background in the core as uncertainty
    of where the object is, rather than shrinking it by ``sqrt(n)``.

    Args:
        depth_map: (H, W) metres, NaN / inf / <= 0 = no point.
        boxes_xyxy: (N, 4) pixels.
        min_points: fewest valid points (>= 1) a core needs; fewer gives NaN.
        range_sigma_m: 1-sigma range noise of the sensor (> 0), metres.

    Returns:
        ``(depth_m, sigma_m)``, both (N,) float64; NaN (both) for a box with
        fewer than ``min_points`` points.

    Raises:
        InvalidInput: a map that is not (H, W), bad boxes or parameters.
    """
    dmap = np.asarray(depth_map, dtype=np.float32)
    if dmap.ndim != 2 or dmap.size == 0:
        raise InvalidInput("depth_map", f"expected a non-empty (H, W) map, got shape "
                                        f"{dmap.shape}")
    if isinstance(min_points, bool) or int(min_points) != min_points or min_points < 1:
        raise InvalidInput("min_points", f"must be a whole number >= 1, got {min_points!r}")
    if not (math.isfinite(range_sigma_m) and range_sigma_m > 0.0):
        raise InvalidInput("range_sigma_m", f"must be > 0 metres, got {range_sigma_m!r}")
    boxes = as_boxes(boxes_xyxy)
    height, width = dmap.shape
    margin = (1.0 - CORE_FRACTION) / 2.0
    bw = boxes[:, 2] - boxes[:, 0]
    bh = boxes[:, 3] - boxes[:, 1]
    c0 = np.clip(np.ceil(boxes[:, 0] + margin * bw), 0, width).astype(np.intp)
    c1 = np.clip(np.floor(boxes[:, 2] - margin * bw) + 1, 0, width).astype(np.intp)
    r0 = np.clip(np.ceil(boxes[:, 1] + margin * bh), 0, height).astype(np.intp)
    r1 = np.clip(np.floor(boxes[:, 3] - margin * bh) + 1, 0, height).astype(np.intp)
    depth = np.full(boxes.shape[0], np.nan)
    sigma = np.full(boxes.shape[0], np.nan)
    # One slice per box: boxes per frame are few and their cores differ in size.
    for i in range(boxes.shape[0]):
        core = dmap[r0[i]:r1[i], c0[i]:c1[i]]
        good = core[np.isfinite(core) & (core > 0.0)].astype(np.float64)
        if good.size < min_points:
            continue
        med = float(np.median(good))
        mad = float(np.median(np.abs(good - med)))
        depth[i] = med
        sigma[i] = math.hypot(range_sigma_m, _MAD_TO_SIGMA * mad)
    return depth, sigma
