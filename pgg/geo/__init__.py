"""Geodesy and camera geometry: WGS84/ECEF/ENU frames, rotations, camera model,
rigid transforms, pose interpolation and pixel -> world projection."""

from pgg.geo.camera import CameraModel
from pgg.geo.frames import (
    EnuFrame,
    check_geodetic,
    ecef_to_geodetic,
    enu_rotation,
    frame_change,
    geodetic_to_ecef,
)
from pgg.geo.pose import DEFAULT_TIME_TOLERANCE_S, PoseSamples, PoseTrack
from pgg.geo.projection import (
    DEPTH_SOURCES,
    DepthSource,
    ProjectedPoints,
    bearing_interval,
    check_bboxes,
    depth_sigma_m,
    project_pixels,
)
from pgg.geo.rotations import (
    matrix_to_quat,
    matrix_to_rpy,
    normalize_quaternions,
    quat_to_matrix,
    rotvec_to_matrix,
    rpy_to_matrix,
    slerp,
)
from pgg.geo.transforms import OPTICAL_TO_BODY_XYZW, Rigid, RigidBatch, camera_rig

__all__ = [
    "DEFAULT_TIME_TOLERANCE_S",
    "DEPTH_SOURCES",
    "OPTICAL_TO_BODY_XYZW",
    "CameraModel",
    "DepthSource",
    "EnuFrame",
    "PoseSamples",
    "PoseTrack",
    "ProjectedPoints",
    "Rigid",
    "RigidBatch",
    "bearing_interval",
    "camera_rig",
    "check_bboxes",
    "check_geodetic",
    "depth_sigma_m",
    "ecef_to_geodetic",
    "enu_rotation",
    "frame_change",
    "geodetic_to_ecef",
    "matrix_to_quat",
    "matrix_to_rpy",
    "normalize_quaternions",
    "project_pixels",
    "quat_to_matrix",
    "rotvec_to_matrix",
    "rpy_to_matrix",
    "slerp",
]
