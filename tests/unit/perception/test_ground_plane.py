"""Flat-ground depth: hand-worked goldens, misses, and sigma_z against a Monte Carlo."""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from pgg.errors import InvalidInput
from pgg.geo.camera import CameraModel
from pgg.geo.transforms import Rigid
from pgg.perception.ground_plane import ground_depth

F, CX, CY = 1000.0, 640.0, 360.0
CAM = CameraModel(1280, 720, F, F, CX, CY)
AT_ORIGIN = Rigid.from_quaternion([0.0, 0.0, 0.0])  # default optical mounting
MOUNT = Rigid.from_quaternion([0.3, 0.0, 1.2])


def _z(pixels: list[list[float]], roll: float = 0.0, pitch: float = 0.0,
       mount: Rigid = AT_ORIGIN, body_height_m: float = 1.2,
       cam: CameraModel = CAM, **kw: float) -> tuple[npt.NDArray[np.float64],
                                                     npt.NDArray[np.float64]]:
    return ground_depth(cam, mount, roll, pitch, np.asarray(pixels, float),
                        body_height_m=body_height_m, **kw)


def test_level_camera_by_hand() -> None:
    # 1.2 m up, level, 100 px below the principal point: tan(depression) = 100 / 1000,
    # ground at 1.2 / 0.1 = 12 m; level camera: z-depth = horizontal distance = 12 m,
    # for every column (a level camera's z-depth of the ground depends on the row only).
    z, _ = _z([[CX, CY + 100], [CX + 400, CY + 100], [CX, CY + 200]])
    np.testing.assert_allclose(z, [12.0, 12.0, 6.0], rtol=1e-12)
    # Same camera height from the mounting instead of the body height.
    z2, _ = _z([[CX, CY + 100]], mount=MOUNT, body_height_m=0.0)
    np.testing.assert_allclose(z2, [12.0], rtol=1e-12)


def test_pitched_camera_by_hand() -> None:
    # Nose down by p = atan(0.1) (REP-103: positive pitch is nose down).
    # Principal ray: depression p, ground at D = 12 m, z-depth = slant = sqrt(144 + 1.44).
    # 100 px lower: depression 2p, tan 2p = 0.2 / 0.99, D = 5.94 m;
    # z = D cos p + h sin p = (5.94 + 0.12) / sqrt(1.01) = 6.029925.
    p = math.atan(0.1)
    z, _ = _z([[CX, CY], [CX, CY + 100]], pitch=p)
    np.testing.assert_allclose(z, [math.sqrt(145.44), 6.06 / math.sqrt(1.01)], rtol=1e-12)


def test_rolled_camera_by_hand() -> None:
    # Roll phi about the optical axis (= body x here): the ray (1, 0, -0.1) drops at
    # 0.1 cos(phi), so the ground is at 12 / cos(phi) along the unchanged axis: 24 m at 60 deg.
    z, _ = _z([[CX, CY + 100]], roll=math.radians(60.0))
    np.testing.assert_allclose(z, [24.0], rtol=1e-12)


def test_distorted_lens_uses_the_undistorted_ray() -> None:
    dist = (-0.2, 0.05, 0.0, 0.0, 0.0)
    cam = CameraModel(1280, 720, F, F, CX, CY, distortion=dist)
    pix = np.array([[1000.0, 600.0]])
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    xy = cv2.undistortPointsIter(pix.reshape(-1, 1, 2), cam.matrix, np.asarray(dist),
                                 np.eye(3), np.eye(3), criteria).reshape(2)
    # Level camera, 1.2 m up: the unnormalized ray (x, y, 1) meets the ground at z = 1.2 / y.
    z, _ = _z(pix.tolist(), cam=cam)
    np.testing.assert_allclose(z, [1.2 / xy[1]], rtol=1e-9)


@pytest.mark.parametrize(("pixel", "kw"), [
    ([CX, CY - 50.0], {}),                      # above the horizon
    ([CX, CY], {}),                             # on it
    ([CX, CY + 10.0], {}),                      # 120 m, beyond max_range_m 80
    ([CX, CY + 100.0], {"max_range_m": 11.0}),  # 12.04 m slant > 11
    ([CX, CY + 100.0], {"body_height_m": -2.0}),  # camera below the ground
])
def test_misses_are_nan_in_both(pixel: list[float], kw: dict[str, float]) -> None:
    params = {"body_height_m": 1.2, "max_range_m": 80.0, **kw}
    z, s = ground_depth(CAM, AT_ORIGIN, 0.0, 0.0, np.array([pixel, [CX, CY + 100.0]]),
                        body_height_m=params["body_height_m"], max_range_m=params["max_range_m"])
    assert math.isnan(z[0]) and math.isnan(s[0])
    if kw.get("body_height_m", 1.2) > 0 and kw.get("max_range_m", 80.0) > 12.1:
        assert z[1] == pytest.approx(12.0)


def test_sigma_by_hand_level_centre_column() -> None:
    # z = h f / dv: dz/dv = -h f / dv^2 = -0.12 m/px -> 0.24 m at 2 px.
    # dz/dpitch = -h / sin^2(a) + h with tan a = 0.1: -1.2 * 101 + 1.2 = -120 m/rad -> 1.2 m.
    # u and roll do not move a level camera's ground z-depth on the centre column.
    _, s = _z([[CX, CY + 100]], sigma_px=2.0, sigma_attitude_rad=0.01)
    assert s[0] == pytest.approx(math.hypot(0.24, 1.2), rel=1e-6)
    _, s0 = _z([[CX, CY + 100]], sigma_px=0.0, sigma_attitude_rad=0.0)
    assert s0[0] == pytest.approx(0.0, abs=1e-9)


def _ground_z_independent(u: npt.NDArray[np.float64], v: npt.NDArray[np.float64],
                          roll: npt.NDArray[np.float64], pitch: npt.NDArray[np.float64],
                          t_cam: tuple[float, float, float],
                          h_body: float) -> npt.NDArray[np.float64]:
    """Pinhole ground z-depth written out by hand (default mounting, Ry(p) Rx(r) levelling)."""
    x, y = (u - CX) / F, (v - CY) / F  # unnormalized optical ray (x, y, 1)
    bx, by, bz = np.ones_like(x), -x, -y  # body = (z, -x, -y) for the optical mounting
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    # Rx(r): (bx, cr by - sr bz, sr by + cr bz); then Ry(p): z' = -sp x + cp z.
    dz = -sp * bx + cp * (sr * by + cr * bz)
    tx, ty, tz = t_cam
    height = h_body - sp * tx + cp * (sr * ty + cr * tz)
    return np.asarray(height / -dz)  # the ray parameter at the ground = its optical z


@pytest.mark.parametrize(("pixel", "roll", "pitch"), [
    ((CX, CY + 200.0), 0.0, 0.0),
    ((900.0, 520.0), 0.03, 0.05),
    ((300.0, 520.0), -0.05, 0.0),
])
def test_sigma_matches_monte_carlo(pixel: tuple[float, float], roll: float,
                                   pitch: float) -> None:
    sig_px, sig_att, n = 2.0, 0.01, 20_000
    t_cam, h_body = (0.3, 0.0, 1.2), 0.3
    mount = Rigid.from_quaternion(list(t_cam))
    z, s = ground_depth(CAM, mount, roll, pitch, np.array([pixel]), body_height_m=h_body,
                        sigma_px=sig_px, sigma_attitude_rad=sig_att)
    one = _ground_z_independent(np.array([pixel[0]]), np.array([pixel[1]]), np.array([roll]),
                                np.array([pitch]), t_cam, h_body)
    assert z[0] == pytest.approx(one[0], rel=1e-9)
    rng = np.random.default_rng(42)
    zs = _ground_z_independent(pixel[0] + sig_px * rng.standard_normal(n),
                               pixel[1] + sig_px * rng.standard_normal(n),
                               roll + sig_att * rng.standard_normal(n),
                               pitch + sig_att * rng.standard_normal(n), t_cam, h_body)
    assert np.all(zs > 0.0)
    # First order underestimates as z ~ 1 / angle curves: ratios 0.988, 0.994, 0.978
    # when pinned (the Monte Carlo's own sampling error is ~0.5 %).
    assert s[0] == pytest.approx(float(np.std(zs)), rel=0.05)


def test_attitude_may_be_per_pixel() -> None:
    z, _ = ground_depth(CAM, AT_ORIGIN, [0.0, math.radians(60.0)], 0.0,
                        np.array([[CX, CY + 100], [CX, CY + 100]]), body_height_m=1.2)
    np.testing.assert_allclose(z, [12.0, 24.0], rtol=1e-12)
    z0, s0 = ground_depth(CAM, AT_ORIGIN, 0.0, 0.0, np.zeros((0, 2)))
    assert z0.shape == s0.shape == (0,)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"sigma_px": -1.0}, "sigma_px"), ({"sigma_attitude_rad": math.nan}, "sigma_attitude_rad"),
    ({"max_range_m": 0.0}, "max_range_m"), ({"body_height_m": math.inf}, "body_height_m"),
])
def test_parameter_checks(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(InvalidInput) as err:
        ground_depth(CAM, AT_ORIGIN, 0.0, 0.0, np.array([[CX, CY + 100]]), **kwargs)
    assert err.value.field == name


def test_input_checks() -> None:
    with pytest.raises(InvalidInput) as err:
        ground_depth(CAM, AT_ORIGIN, 0.0, 0.0, np.array([[1.0, 2.0, 3.0]]))
    assert err.value.field == "pixels"
    with pytest.raises(InvalidInput) as err:
        ground_depth(CAM, AT_ORIGIN, [0.0, 0.1, 0.2], 0.0, np.array([[CX, CY], [CX, CY]]))
    assert err.value.field == "roll_rad"
