"""LiDAR depth maps and sparse box depth: hand-worked projections, z-buffer, errors."""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from pgg.errors import InvalidInput
from pgg.geo.camera import CameraModel
from pgg.geo.transforms import Rigid
from pgg.perception.depth import box_depth
from pgg.perception.lidar import lidar_depth_map, lidar_points, sparse_box_depth

CAM = CameraModel(width_px=1280, height_px=720, fx_px=1000.0, fy_px=1000.0, cx_px=640.0,
                  cy_px=360.0)
#: Default optical mounting (camera z = body x, x = -body y, y = -body z), 0.3 m ahead of
#: and 1.2 m above the body origin.
MOUNT = Rigid.from_quaternion([0.3, 0.0, 1.2])


def _bytes(points: list[list[float]]) -> bytes:
    return np.asarray(points, dtype="<f4").tobytes()


def _hits(dmap: npt.NDArray[np.float32]) -> dict[tuple[int, int], float]:
    rows, cols = np.nonzero(np.isfinite(dmap))
    return {(int(r), int(c)): float(dmap[r, c]) for r, c in zip(rows, cols, strict=True)}


def test_hand_worked_projection() -> None:
    # Body (10, 0, 0) is (9.7, 0, -1.2) from the camera in body axes -> optical
    # (x, y, z) = (0, 1.2, 9.7): u = 640, v = 360 + 1000 * 1.2 / 9.7 = 483.71 -> row 484.
    # Body (20, 2, 0.2) -> optical (-2, 1.0, 19.7): u = 640 - 2000 / 19.7 = 538.48 -> 538,
    # v = 360 + 1000 / 19.7 = 410.76 -> 411.
    dmap = lidar_depth_map(_bytes([[10, 0, 0], [20, 2, 0.2]]), CAM, MOUNT)
    assert dmap.shape == (720, 1280) and dmap.dtype == np.float32
    hits = _hits(dmap)
    assert hits.keys() == {(484, 640), (411, 538)}
    assert hits[(484, 640)] == pytest.approx(9.7, abs=1e-5)
    assert hits[(411, 538)] == pytest.approx(19.7, abs=1e-5)


def test_lidar_mounting_is_applied() -> None:
    # LiDAR 0.5 m ahead, 1.5 m up, turned 90 deg left (its x axis = body y):
    # body = Rz(90) p + t, so body (10, 0, 0) is LiDAR (0, -9.5, -1.5).
    body_from_lidar = Rigid(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
                            np.array([0.5, 0.0, 1.5]))
    dmap = lidar_depth_map(np.array([[0.0, -9.5, -1.5]]), CAM, MOUNT, body_from_lidar)
    hits = _hits(dmap)
    assert list(hits) == [(484, 640)]
    assert hits[(484, 640)] == pytest.approx(9.7, abs=1e-5)


def test_distortion_matches_opencv_project_points() -> None:
    cam = CameraModel(1280, 720, 1000.0, 1000.0, 640.0, 360.0,
                      distortion=(-0.1, 0.02, 0.001, -0.0005, 0.0))
    rng = np.random.default_rng(3)
    body = np.column_stack([rng.uniform(5, 30, 50), rng.uniform(-8, 8, 50),
                            rng.uniform(-1, 3, 50)])
    dmap = lidar_depth_map(body, cam, MOUNT)
    cam_pts = MOUNT.inverse().apply(body)
    uv, _ = cv2.projectPoints(cam_pts, np.zeros(3), np.zeros(3), cam.matrix,
                              np.asarray(cam.distortion))
    uv = uv.reshape(-1, 2)
    on = (np.rint(uv[:, 0]) >= 0) & (np.rint(uv[:, 0]) < 1280) \
        & (np.rint(uv[:, 1]) >= 0) & (np.rint(uv[:, 1]) < 720)
    assert on.sum() >= 30
    for (u, v), z in zip(uv[on], cam_pts[on, 2], strict=True):
        assert dmap[int(np.rint(v)), int(np.rint(u))] <= z + 1e-5


def test_nearest_point_wins_either_order() -> None:
    # (19.7, 0, -1.2) lies on the camera ray through body (10, 0, 0), twice as far.
    orders: list[list[list[float]]] = [[[10, 0, 0], [19.7, 0, -1.2]],
                                       [[19.7, 0, -1.2], [10, 0, 0]]]
    for pts in orders:
        hits = _hits(lidar_depth_map(_bytes(pts), CAM, MOUNT))
        assert list(hits) == [(484, 640)]
        assert hits[(484, 640)] == pytest.approx(9.7, abs=1e-5)


def test_points_behind_too_near_or_off_image_are_dropped() -> None:
    pts: list[list[float]] = [[-5, 0, 0],  # behind the camera
                              [0.35, 0, 1.2],  # 5 cm ahead of the lens: below min_z_m 0.1
                              [10, 30, 0],  # far left, off the image
                              [0.3, 0, 10]]  # straight above: z = 0
    assert not np.isfinite(lidar_depth_map(_bytes(pts), CAM, MOUNT)).any()


def test_points_folded_back_by_the_distortion_polynomial_are_dropped() -> None:
    # k1 = -0.1: r (1 - 0.1 r^2) is 0 at r = sqrt(10), so a point 72 deg off axis
    # would project onto the principal point; at r = 3.3 it lands mirrored on the image.
    cam = CameraModel(1280, 720, 1000.0, 1000.0, 640.0, 360.0,
                      distortion=(-0.1, 0.0, 0.0, 0.0, 0.0))
    z = 5.0
    cam_pts = np.array([[math.sqrt(10.0) * z, 0.0, z], [3.3 * z, 0.0, z]])
    assert np.all(cam.contains(cam.project(cam_pts)))  # the trap is real
    body = MOUNT.apply(cam_pts)
    assert not np.isfinite(lidar_depth_map(body, cam, MOUNT)).any()


def test_splat_fills_a_disc_and_near_still_wins() -> None:
    one = lidar_depth_map(_bytes([[10, 0, 0]]), CAM, MOUNT, splat_px=1)
    # A radius-1 disc is the pixel and its 4 neighbours (OpenCV's 3x3 ellipse).
    assert set(_hits(one)) == {(484, 640), (483, 640), (485, 640), (484, 639), (484, 641)}
    # A far point two columns right of the near one, twice as far: optical
    # (0.0388, 2.4, 19.4) -> u = 640 + 1000 * 0.0388 / 19.4 = 642, v = 483.71 -> 484.
    # Their discs overlap at column 641, where the near point wins.
    far = [19.7, -0.0388, -1.2]
    both = lidar_depth_map(_bytes([[10, 0, 0], far]), CAM, MOUNT, splat_px=1)
    hits = _hits(both)
    assert hits[(484, 640)] == pytest.approx(9.7, abs=1e-5)
    assert hits[(484, 641)] == pytest.approx(9.7, abs=1e-5)
    assert hits[(484, 642)] > 15.0


def test_empty_and_non_finite_points() -> None:
    dmap = lidar_depth_map(np.zeros((0, 3)), CAM, MOUNT)
    assert dmap.shape == (720, 1280) and not np.isfinite(dmap).any()
    pts = lidar_points(_bytes([[np.nan, 0, 0], [10, 0, 0], [np.inf, 1, 1]]))
    np.testing.assert_array_equal(pts, [[10, 0, 0]])


@pytest.mark.parametrize("bad", [b"\x00" * 13, np.zeros((4, 2)), np.zeros(3), "abc"])
def test_malformed_points_name_the_field(bad: object) -> None:
    field = "frames[3].lidar.points_xyz_f32"
    with pytest.raises(InvalidInput) as err:
        lidar_depth_map(bad, CAM, MOUNT, field=field)  # type: ignore[arg-type]
    assert err.value.field == field


@pytest.mark.parametrize(("kwargs", "name"), [({"min_z_m": 0.0}, "min_z_m"),
                                              ({"splat_px": -1}, "splat_px"),
                                              ({"splat_px": 1.5}, "splat_px")])
def test_parameter_checks(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(InvalidInput) as err:
        lidar_depth_map(np.zeros((0, 3)), CAM, MOUNT, **kwargs)  # type: ignore[arg-type]
    assert err.value.field == name


def test_sparse_box_depth_by_hand() -> None:
    dmap = np.full((100, 100), np.nan, np.float32)
    # Box (20, 20, 60, 60): core columns/rows ceil(30) .. floor(50) = 30..50.
    for (r, c), z in zip([(30, 30), (40, 35), (45, 50), (50, 41), (33, 33)],
                         [10.0, 10.1, 9.9, 10.05, 30.0], strict=True):
        dmap[r, c] = z
    dmap[21, 21] = 1.0  # inside the box, outside its core: ignored
    depth, sigma = sparse_box_depth(dmap, [[20, 20, 60, 60]])
    # median 10.05; |z - 10.05| sorted = 0, .05, .05, .15, 19.95 -> MAD 0.05;
    # sigma = sqrt(0.03^2 + (1.4826 * 0.05)^2) = 0.079971
    assert depth[0] == pytest.approx(10.05, abs=1e-6)
    assert sigma[0] == pytest.approx(0.079971, abs=2e-6)


def test_sparse_box_depth_needs_min_points() -> None:
    dmap = np.full((100, 100), np.nan, np.float32)
    dmap[40, 40] = dmap[41, 41] = 5.0
    depth, sigma = sparse_box_depth(dmap, [[20, 20, 60, 60], [0, 0, 10, 10]])
    assert np.isnan(depth).all() and np.isnan(sigma).all()
    depth, sigma = sparse_box_depth(dmap, [[20, 20, 60, 60]], min_points=2,
                                    range_sigma_m=0.05)
    assert depth[0] == 5.0 and sigma[0] == pytest.approx(0.05)


def test_sparse_box_depth_agrees_with_box_depth_on_a_dense_map() -> None:
    rng = np.random.default_rng(7)
    dmap = rng.uniform(2.0, 40.0, (120, 160)).astype(np.float32)
    boxes = np.array([[10.2, 5.7, 70.9, 99.1], [100, 30, 159, 119], [-20, -20, 30, 30]])
    depth, _ = sparse_box_depth(dmap, boxes, min_points=1)
    np.testing.assert_allclose(depth, box_depth(dmap, boxes), rtol=1e-6)


def test_sparse_box_depth_checks() -> None:
    with pytest.raises(InvalidInput, match="depth_map"):
        sparse_box_depth(np.zeros(5), [[0, 0, 1, 1]])
    with pytest.raises(InvalidInput, match="boxes_xyxy"):
        sparse_box_depth(np.zeros((5, 5)), [[3, 0, 1, 1]])
    with pytest.raises(InvalidInput, match="min_points"):
        sparse_box_depth(np.zeros((5, 5)), [[0, 0, 1, 1]], min_points=0)
