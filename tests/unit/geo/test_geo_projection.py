"""pgg.geo.projection: hand-worked geometry, the depth models and a Monte-Carlo oracle."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pgg.errors import InvalidInput
from pgg.geo import (
    OPTICAL_TO_BODY_XYZW,
    CameraModel,
    EnuFrame,
    ProjectedPoints,
    Rigid,
    bearing_interval,
    check_bboxes,
    project_pixels,
)

FRAME = EnuFrame(47.1410, 9.5209, 455.0)
CAM = CameraModel(2448, 2048, 2200.0, 2200.0, 1224.0, 1024.0, stereo_baseline_m=0.46)
LENS = CameraModel(1392, 512, 984.2439, 980.8141, 690.0, 233.1966,
                   (-0.3745594, 0.2049385, 1.110145e-03, 1.379375e-03, -0.07084798),
                   stereo_baseline_m=0.54)
H = 1.2
MOUNT = Rigid.from_quaternion([0.0, 0.0, H], OPTICAL_TO_BODY_XYZW)


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def project(pixels: Any, depth: Any, yaw: float = 0.0, **kw: Any) -> ProjectedPoints:
    n = np.atleast_2d(pixels).shape[0]
    args: dict[str, Any] = {"depth_source": "stereo", "sigma_pos_m": 0.0, "sigma_yaw_rad": 0.0}
    args.update(kw)
    camera = args.pop("camera", CAM)
    return project_pixels(FRAME, camera, MOUNT, np.broadcast_to(yaw_matrix(yaw), (n, 3, 3)),
                          np.zeros((n, 3)), pixels, depth, **args)


@pytest.mark.parametrize(("yaw", "pixel", "want"), [
    (0.0, (1224.0, 1024.0), (10.0, 0.0, H)),                 # looking East, centre pixel
    (np.pi / 2, (1224.0, 1024.0), (0.0, 10.0, H)),           # looking North
    (0.0, (1224.0 + 220.0, 1024.0), (10.0, -1.0, H)),        # 0.1 rad right of centre = South
    (0.0, (1224.0, 1024.0 - 440.0), (10.0, 0.0, H + 2.0)),   # above centre = Up
])
def test_hand_worked_points(yaw: float, pixel: tuple[float, float],
                            want: tuple[float, float, float]) -> None:
    got = project([pixel], [10.0], yaw)
    np.testing.assert_allclose(got.point_enu, [want], atol=1e-9)
    np.testing.assert_allclose(got.camera_enu, [[0.0, 0.0, H]], atol=1e-12)
    ray = np.array(want) - [0.0, 0.0, H]
    np.testing.assert_allclose(got.ray_enu, [ray / np.linalg.norm(ray)], atol=1e-12)


def test_ecef_output_matches_frame() -> None:
    got = project([(1224.0, 1024.0)], [10.0])
    np.testing.assert_allclose(got.point_ecef, FRAME.to_ecef([[10.0, 0.0, H]]), atol=1e-6)
    r = FRAME.rotation
    np.testing.assert_allclose(r @ got.cov_ecef[0] @ r.T, got.cov_enu[0], atol=1e-12)


@pytest.mark.parametrize("z", [5.0, 20.0, 80.0, 200.0])
def test_stereo_sigma_z_grows_as_z_squared(z: float) -> None:
    got = project([(1224.0, 1024.0)], [z], sigma_px=0.0, sigma_disp_px=0.5)
    sigma_z = z**2 * 0.5 / (2200.0 * 0.46)  # along East = camera z
    assert np.sqrt(got.cov_enu[0, 0, 0]) == pytest.approx(sigma_z, rel=1e-12)
    assert got.cov_enu[0, 1, 1] == pytest.approx(0.0, abs=1e-20)


@pytest.mark.parametrize(("source", "z"), [("lidar", 30.0), ("given", 12.0)])
def test_relative_depth_sigma_and_pixel_noise(source: str, z: float) -> None:
    got = project([(1224.0, 1024.0)], [z], depth_source=source, sigma_depth_rel=0.02,
                  sigma_px=2.0)
    cov = got.cov_enu[0]
    assert np.sqrt(cov[0, 0]) == pytest.approx(0.02 * z)       # depth along the ray (East)
    assert np.sqrt(cov[1, 1]) == pytest.approx(2.0 * z / 2200.0)  # pixel noise across it
    assert np.sqrt(cov[2, 2]) == pytest.approx(2.0 * z / 2200.0)


def test_per_detection_depth_sigma_overrides_the_model_where_given() -> None:
    got = project([(1224.0, 1024.0)] * 2, [40.0, 40.0], sigma_px=0.0, sigma_disp_px=0.5,
                  sigma_depth_m=[0.3, np.nan])
    assert np.sqrt(got.cov_enu[0, 0, 0]) == pytest.approx(0.3)  # e.g. a LiDAR return
    assert np.sqrt(got.cov_enu[1, 0, 0]) == pytest.approx(40.0**2 * 0.5 / (2200.0 * 0.46))
    with pytest.raises(InvalidInput) as err:
        project([(1224.0, 1024.0)], [40.0], sigma_depth_m=[-1.0])
    assert err.value.field == "sigma_depth_m"


def test_pose_terms_hand_worked() -> None:
    got = project([(1224.0, 1024.0)], [10.0], sigma_px=0.0, sigma_disp_px=0.0,
                  sigma_pos_m=[1.5], sigma_yaw_rad=[0.01])
    # sigma_pos^2 on every axis; yaw swings the 10 m lever arm North: (10 * 0.01)^2.
    np.testing.assert_allclose(got.cov_enu[0], np.diag([2.25, 2.25 + 0.01, 2.25]), atol=1e-12)


def monte_carlo(camera: CameraModel, r_wb: np.ndarray, pos: np.ndarray, mount: Rigid,
                pixel: np.ndarray, z: float, sigma_z: float, sigma_px: float,
                sigma_pos: float, sigma_yaw: float, n: int = 200_000) -> np.ndarray:
    """Sample the noisy chain with OpenCV's undistortion and scipy rotations."""
    rng = np.random.default_rng(2024)
    uv = pixel + sigma_px * rng.standard_normal((n, 2))
    zs = z + sigma_z * rng.standard_normal(n)
    norm = cv2.undistortPointsIter(uv[:, None, :], camera.matrix,
                                   np.array(camera.distortion), None, None,
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-14))
    p_cam = np.column_stack([norm[:, 0, :], np.ones(n)]) * zs[:, None]
    p_body = p_cam @ mount.rotation.T + mount.translation
    yaw_noise = Rotation.from_euler("z", sigma_yaw * rng.standard_normal((n, 1))).as_matrix()
    p_enu = (np.einsum("nij,jk,nk->ni", yaw_noise, r_wb, p_body) + pos
             + sigma_pos * rng.standard_normal((n, 3)))
    return np.cov(p_enu.T)


MC_CASES = [
    # camera, depth source, depth m, pixel, rpy, sigma_pos m, sigma_yaw rad
    (CAM, "stereo", 25.0, (300.0, 1500.0), (0.05, -0.08, 2.0), 0.5, 0.01),
    (LENS, "stereo", 15.0, (80.0, 460.0), (0.0, 0.1, -2.5), 0.2, 0.02),
    (LENS, "lidar", 40.0, (1300.0, 30.0), (-0.1, 0.0, 0.7), 0.0, 0.005),
    (CAM, "given", 60.0, (1224.0, 1024.0), (0.0, 0.0, 0.0), 1.0, 0.0),
]


@pytest.mark.parametrize(("camera", "source", "z", "pixel", "rpy", "s_pos", "s_yaw"), MC_CASES)
def test_covariance_matches_monte_carlo(camera: CameraModel, source: str, z: float,
                                        pixel: tuple[float, float],
                                        rpy: tuple[float, float, float], s_pos: float,
                                        s_yaw: float) -> None:
    r_wb = Rotation.from_euler("ZYX", rpy[::-1]).as_matrix()
    pos = np.array([100.0, -50.0, 3.0])
    mount = Rigid.from_quaternion([0.3, 0.1, 1.2], OPTICAL_TO_BODY_XYZW)
    got = project_pixels(FRAME, camera, mount, r_wb[None], pos[None], [pixel], [z],
                         depth_source=source, sigma_disp_px=0.5, sigma_px=1.5,
                         sigma_depth_rel=0.02, sigma_pos_m=[s_pos], sigma_yaw_rad=[s_yaw])
    b = camera.stereo_baseline_m or 1.0
    sigma_z = z**2 * 0.5 / (camera.fx_px * b) if source == "stereo" else 0.02 * z
    want = monte_carlo(camera, r_wb, pos, mount, np.array(pixel), z, sigma_z, 1.5, s_pos, s_yaw)
    cov = got.cov_enu[0]
    scale = np.sqrt(np.outer(np.diag(want), np.diag(want)))
    np.testing.assert_allclose(np.diag(cov), np.diag(want), rtol=0.03)
    assert np.max(np.abs(cov - want) / scale) < 0.02  # correlations agree too
    # Mean check: the projected point is the noise-free chain.
    p_body = mount.apply(z * np.r_[camera.undistort([pixel])[0], 1.0])[0]
    np.testing.assert_allclose(got.point_enu[0], r_wb @ p_body + pos, atol=1e-9)


def test_bearing_interval_hand_worked() -> None:
    half = 2200.0 * np.tan(0.2)
    box = [[1224.0 - half, 900.0, 1224.0 + half, 1148.0]]
    got = bearing_interval(CAM, MOUNT, yaw_matrix(0.0), box)
    np.testing.assert_allclose(got, [[-0.2, 0.2]], atol=1e-12)
    # Facing West the interval straddles +-pi; it is not split.
    got = bearing_interval(CAM, MOUNT, yaw_matrix(np.pi), box)
    np.testing.assert_allclose(got, [[np.pi - 0.2, np.pi + 0.2]], atol=1e-12)
    # Edges beyond the image are clipped to it: the right half only.
    box = [[1224.0, 900.0, 1e5, 1148.0]]
    got = bearing_interval(CAM, MOUNT, yaw_matrix(1.0), box)
    np.testing.assert_allclose(got, [[1.0 - np.arctan(1224.0 / 2200.0), 1.0]], atol=1e-12)


def test_bearing_interval_with_distortion_matches_cv2_rays() -> None:
    boxes = np.array([[10.0, 100.0, 400.0, 300.0], [700.0, 0.0, 1392.0, 50.0]])
    r_wb = Rotation.from_euler("ZYX", [0.4, 0.05, -0.03]).as_matrix()
    got = bearing_interval(LENS, MOUNT, r_wb, boxes)
    yc = 0.5 * (boxes[:, 1] + boxes[:, 3])
    edges = np.array([[boxes[:, 0], yc], [boxes[:, 2], yc]]).transpose(0, 2, 1).reshape(-1, 2)
    norm = cv2.undistortPointsIter(edges[:, None, :], LENS.matrix, np.array(LENS.distortion),
                                   None, None,
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-14))
    rays = np.column_stack([norm[:, 0, :], np.ones(4)]) @ MOUNT.rotation.T @ r_wb.T
    az = np.arctan2(rays[:, 1], rays[:, 0]).reshape(2, 2)  # rows: left edges, right edges
    np.testing.assert_allclose(got, np.column_stack([az[1], az[0]]), atol=1e-7)
    assert np.all(got[:, 1] > got[:, 0])


@pytest.mark.parametrize(("depth", "index"), [
    ([10.0, 0.0], 1), ([-1.0, 5.0], 0), ([5.0, np.nan], 1), ([np.inf, 5.0], 0)])
def test_bad_depth_names_field_and_index(depth: list[float], index: int) -> None:
    with pytest.raises(InvalidInput) as info:
        project([(1.0, 1.0), (2.0, 2.0)], depth)
    assert info.value.field == "depth_m"
    assert f"index {index}" in info.value.reason


@pytest.mark.parametrize(("kw", "field"), [
    ({"pixels": [(1.0, np.nan)]}, "pixels"),
    ({"pixels": [(1.0, 2.0, 3.0)]}, "pixels"),
    ({"depth": [1.0, 2.0]}, "depth_m"),
    ({"depth_source": "sonar"}, "depth_source"),
    ({"camera": CameraModel(640, 480, 500.0, 500.0, 320.0, 240.0)}, "camera.stereo_baseline_m"),
    ({"sigma_px": -1.0}, "sigma_px"),
    ({"sigma_disp_px": float("nan")}, "sigma_disp_px"),
    ({"sigma_pos_m": [-1.0]}, "sigma_pos_m"),
    ({"sigma_yaw_rad": [np.nan]}, "sigma_yaw_rad"),
])
def test_bad_inputs_name_field(kw: dict[str, Any], field: str) -> None:
    pixels = kw.pop("pixels", [(1.0, 1.0)])
    depth = kw.pop("depth", [5.0])
    with pytest.raises(InvalidInput) as info:
        project(pixels, depth, **kw)
    assert info.value.field == field


def test_bad_pose_arrays_name_field() -> None:
    with pytest.raises(InvalidInput) as info:
        project_pixels(FRAME, CAM, MOUNT, np.eye(3)[None] * np.nan, np.zeros((1, 3)),
                       [(1.0, 1.0)], [5.0], depth_source="given", sigma_pos_m=0.0,
                       sigma_yaw_rad=0.0)
    assert info.value.field == "world_from_body_rot"
    with pytest.raises(InvalidInput) as info:
        project_pixels(FRAME, CAM, MOUNT, np.eye(3), np.zeros((2, 3)), [(1.0, 1.0)], [5.0],
                       depth_source="given", sigma_pos_m=0.0, sigma_yaw_rad=0.0)
    assert info.value.field == "body_pos_enu"


@pytest.mark.parametrize(("box", "why"), [
    ([10.0, 10.0, 10.0, 20.0], "x1 > x0"), ([10.0, 30.0, 20.0, 20.0], "y1 > y0"),
    ([-50.0, 10.0, -1.0, 20.0], "outside"), ([10.0, 2048.0, 20.0, 2100.0], "outside"),
    ([10.0, np.nan, 20.0, 30.0], "finite"),
])
def test_bad_bboxes(box: list[float], why: str) -> None:
    boxes = [[0.0, 0.0, 5.0, 5.0], box]
    with pytest.raises(InvalidInput) as info:
        check_bboxes(boxes, CAM)
    assert info.value.field == "bbox_xyxy_px"
    assert why in info.value.reason
    assert "index 1" in info.value.reason
    with pytest.raises(InvalidInput):
        bearing_interval(CAM, MOUNT, np.eye(3), boxes)


def test_partly_outside_bbox_is_accepted() -> None:
    got = check_bboxes([[-10.0, -10.0, 5.0, 5.0]], CAM)
    np.testing.assert_allclose(got, [[-10.0, -10.0, 5.0, 5.0]])


def test_projected_points_checks_shapes() -> None:
    with pytest.raises(InvalidInput) as info:
        ProjectedPoints(FRAME, np.zeros((2, 3)), np.zeros((2, 3, 3)), np.zeros((2, 3)),
                        np.zeros((1, 3)))
    assert info.value.field == "ray_enu"
    assert "(2, 3)" in info.value.reason


def test_attitude_must_be_a_rotation() -> None:
    bad = np.stack([np.eye(3), np.diag([1.0, 2.0, 1.0])])
    with pytest.raises(InvalidInput) as info:
        project_pixels(FRAME, CAM, MOUNT, bad, np.zeros((2, 3)), [(1.0, 1.0)] * 2, [5.0, 5.0],
                       depth_source="given", sigma_pos_m=0.0, sigma_yaw_rad=0.0)
    assert info.value.field == "world_from_body_rot"
    assert "index 1" in info.value.reason


def test_rotations_per_pose_give_the_per_detection_bits() -> None:
    # rot_index: one rotation per pose, indexed per detection; the same arithmetic
    # per row, so the same bits as passing each detection its own copy
    rng = np.random.default_rng(7)
    r_pose = Rotation.from_euler("ZYX", rng.uniform(-3.0, 3.0, (6, 3))).as_matrix()
    fi = rng.integers(0, 6, 50)
    px = np.column_stack([rng.uniform(0.0, 1392.0, 50), rng.uniform(0.0, 512.0, 50)])
    z = rng.uniform(2.0, 150.0, 50)
    pos = rng.normal(0.0, 50.0, (50, 3))
    args = dict(depth_source="stereo", sigma_pos_m=0.3, sigma_yaw_rad=0.01)
    each = project_pixels(FRAME, LENS, MOUNT, r_pose[fi], pos, px, z, **args)
    shared = project_pixels(FRAME, LENS, MOUNT, r_pose, pos, px, z, rot_index=fi, **args)
    for name in ("point_enu", "cov_enu", "camera_enu", "ray_enu"):
        assert getattr(each, name).tobytes() == getattr(shared, name).tobytes(), name
    boxes = np.column_stack([px - 20.0, px + 20.0])
    assert (bearing_interval(LENS, MOUNT, r_pose[fi], boxes).tobytes()
            == bearing_interval(LENS, MOUNT, r_pose, boxes, rot_index=fi).tobytes())


@pytest.mark.parametrize("rot_index", [[0, 2], [0], [0.0, 1.0], [-1, 0]])
def test_rot_index_must_index_the_poses(rot_index: list[float]) -> None:
    r_pose = np.stack([yaw_matrix(0.0), yaw_matrix(1.0)])
    with pytest.raises(InvalidInput) as err:
        project_pixels(FRAME, CAM, MOUNT, r_pose, np.zeros((2, 3)), [[600.0, 500.0]] * 2,
                       [10.0, 10.0], depth_source="given", sigma_pos_m=0.0,
                       sigma_yaw_rad=0.0, rot_index=np.asarray(rot_index))
    assert err.value.field == "rot_index"


def test_rot_index_checks_each_pose_rotation() -> None:
    r_pose = np.stack([yaw_matrix(0.0), 2.0 * yaw_matrix(1.0)])
    with pytest.raises(InvalidInput, match="proper rotation"):
        project_pixels(FRAME, CAM, MOUNT, r_pose, np.zeros((1, 3)), [[600.0, 500.0]], [10.0],
                       depth_source="given", sigma_pos_m=0.0, sigma_yaw_rad=0.0,
                       rot_index=np.array([0]))
