"""pgg.geo.camera against cv2.projectPoints / cv2.undistortPointsIter and round trips."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest

from pgg.errors import InvalidInput
from pgg.geo import CameraModel

# KITTI raw 2011_09_26 cam 00 calibration (calib_cam_to_cam.txt): a real lens, all 5 terms.
KITTI = CameraModel(1392, 512, 984.2439, 980.8141, 690.0, 233.1966,
                    (-0.3745594, 0.2049385, 1.110145e-03, 1.379375e-03, -0.07084798))
# A phone-like lens with tangential terms, and an ideal pinhole.
PHONE = CameraModel(4032, 3024, 3000.0, 3010.0, 2010.0, 1515.0,
                    (0.09, -0.23, -4e-4, 7e-4, 0.05), stereo_baseline_m=0.12)
PINHOLE = CameraModel(640, 480, 500.0, 500.0, 320.0, 240.0)
CAMERAS = {"kitti": KITTI, "phone": PHONE, "pinhole": PINHOLE}


def grid_pixels(cam: CameraModel, n: int = 25) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(0, cam.width_px, n), np.linspace(0, cam.height_px, n))
    return np.column_stack([u.ravel(), v.ravel()])


def cv_dist(cam: CameraModel) -> np.ndarray:
    return np.array(cam.distortion, dtype=np.float64)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_project_matches_cv2(name: str) -> None:
    cam = CAMERAS[name]
    # Points whose undistorted image covers the field of view (back-projected by OpenCV).
    rng = np.random.default_rng(3)
    pix = grid_pixels(cam)
    norm = cv2.undistortPointsIter(pix[:, None, :], cam.matrix, cv_dist(cam), None, None,
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
    z = rng.uniform(0.5, 80.0, pix.shape[0])
    pts = np.column_stack([norm[:, 0, :] * z[:, None], z])
    want, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.matrix, cv_dist(cam))
    np.testing.assert_allclose(cam.project(pts), want[:, 0, :], atol=1e-6)
    np.testing.assert_allclose(cam.project(pts), pix, atol=1e-4)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_undistort_matches_cv2_and_round_trips(name: str) -> None:
    cam = CAMERAS[name]
    pix = grid_pixels(cam)
    got = cam.undistort(pix)
    want = cv2.undistortPointsIter(pix[:, None, :], cam.matrix, cv_dist(cam), None, None,
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15))
    np.testing.assert_allclose(got, want[:, 0, :], atol=1e-7)
    # Our own inverse is tighter than OpenCV's fixed-point one: re-distort to < 1e-9 px.
    back = cam.project(np.column_stack([got, np.ones(len(got))]))
    assert np.max(np.abs(back - pix)) < 1e-9


def test_distort_matches_cv2_normalized() -> None:
    xy = np.random.default_rng(5).uniform(-0.6, 0.6, (100, 2))
    want, _ = cv2.projectPoints(np.column_stack([xy, np.ones(100)]), np.zeros(3), np.zeros(3),
                                np.eye(3), cv_dist(KITTI))
    np.testing.assert_allclose(KITTI.distort(xy), want[:, 0, :], atol=1e-12)


def test_distortion_jacobian_matches_finite_differences() -> None:
    xy = np.random.default_rng(9).uniform(-0.5, 0.5, (20, 2))
    h = 1e-7
    num = np.stack([(PHONE.distort(xy + h * e) - PHONE.distort(xy - h * e)) / (2 * h)
                    for e in np.eye(2)], axis=2)
    np.testing.assert_allclose(PHONE.distortion_jacobian(xy), num, atol=1e-7)


def test_ray_is_unit_and_hand_worked_pinhole() -> None:
    rays = PINHOLE.ray([[320.0, 240.0], [820.0, 240.0], [320.0, -260.0]])
    s = 1.0 / np.sqrt(2.0)
    np.testing.assert_allclose(rays, [[0, 0, 1], [s, 0, s], [0, -s, s]], atol=1e-12)
    rays = KITTI.ray(grid_pixels(KITTI))
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    assert np.all(rays[:, 2] > 0)


def test_contains() -> None:
    got = PINHOLE.contains([[0, 0], [640, 480], [-0.1, 10], [10, 480.5], [320, 240]])
    assert got.tolist() == [True, True, False, False, True]


def test_project_behind_camera_rejected() -> None:
    with pytest.raises(InvalidInput) as info:
        PINHOLE.project([[0, 0, 1.0], [0, 0, -1.0]])
    assert info.value.field == "points_cam"
    assert "index 1" in info.value.reason


def test_undistort_rejects_nan_and_uninvertible_pixels() -> None:
    with pytest.raises(InvalidInput) as info:
        KITTI.undistort([[np.nan, 1.0]])
    assert info.value.field == "pixels"
    # Far outside the image KITTI's polynomial folds back and has no inverse.
    with pytest.raises(InvalidInput) as info:
        KITTI.undistort([[100.0, 100.0], [1e5, 1e5]])
    assert info.value.field == "pixels"
    assert "index 1" in info.value.reason


def test_invertible_says_which_pixels_undistort() -> None:
    """Hand-worked: x_d = x (1 + k1 x^2) with k1 = -0.8 peaks at x = sqrt(1 / 2.4), where
    x_d = 0.430; pixels farther than 0.430 * fx from the centre have no inverse."""
    cam = CameraModel(**GOOD, distortion=(-0.8, 0.0, 0.0, 0.0, 0.0))
    # 0.48 has no root before the fold; Newton finds x = -1.307 (-1.307 + 0.8 * 1.307^3
    # = 0.48), through the centre and past the fold: not the pixel's ray
    pixels = [[320.0 + 0.40 * 500.0, 240.0], [320.0 - 0.45 * 500.0, 240.0], [320.0, 240.0],
              [320.0 + 0.48 * 500.0, 240.0]]
    assert cam.invertible(pixels).tolist() == [True, False, True, False]
    assert cam.invertible(np.zeros((0, 2))).shape == (0,)
    with pytest.raises(InvalidInput, match="index 1"):
        cam.undistort(pixels)
    assert np.allclose(cam.undistort([pixels[0]]), _undistort_1d(0.40, -0.8), atol=1e-12)
    assert CameraModel(**GOOD).invertible([[1e6, -1e6]]).tolist() == [True]


def _undistort_1d(x_d: float, k1: float) -> list[list[float]]:
    """The root of x (1 + k1 x^2) = x_d nearest 0, by numpy's polynomial roots."""
    roots = np.roots([k1, 0.0, 1.0, -x_d])
    real = roots[np.abs(roots.imag) < 1e-12].real
    return [[float(real[np.argmin(np.abs(real))]), 0.0]]


GOOD: dict[str, Any] = {"width_px": 640, "height_px": 480, "fx_px": 500.0, "fy_px": 500.0,
                        "cx_px": 320.0, "cy_px": 240.0}


@pytest.mark.parametrize(("override", "field"), [
    ({"width_px": 0}, "width_px"), ({"height_px": -3}, "height_px"),
    ({"width_px": 640.5}, "width_px"), ({"fx_px": 0.0}, "fx_px"), ({"fy_px": -1.0}, "fy_px"),
    ({"fx_px": float("nan")}, "fx_px"), ({"cx_px": float("inf")}, "cx_px"),
    ({"cy_px": "240"}, "cy_px"), ({"distortion": (0.1, 0.0, 0.0, 0.0)}, "distortion"),
    ({"distortion": (0.1, float("nan"), 0.0, 0.0, 0.0)}, "distortion"),
    ({"stereo_baseline_m": 0.0}, "stereo_baseline_m"),
    ({"stereo_baseline_m": float("nan")}, "stereo_baseline_m"),
])
def test_bad_camera_names_field(override: dict[str, Any], field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        CameraModel(**{**GOOD, **override})
    assert info.value.field == field


def test_camera_is_frozen_and_normalizes_distortion() -> None:
    cam = CameraModel(**GOOD, distortion=[0.1, 0, 0, 0, 0])  # type: ignore[arg-type]
    assert cam.distortion == (0.1, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(AttributeError):
        cam.fx_px = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("pixel", [(1e12, 1e12), (-3e4, 2e4), (690.0, 1e7)])
def test_undistort_far_outside_fails_cleanly(pixel: tuple[float, float]) -> None:
    # No RuntimeWarning (filterwarnings=error) and no LinAlgError: an InvalidInput.
    with pytest.raises(InvalidInput) as info:
        KITTI.undistort([pixel])
    assert info.value.field == "pixels"
