"""StereoConfig validation, bad inputs, the left-right check and rectification."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pgg.errors import InvalidInput
from pgg.geo import CameraModel, rpy_to_matrix
from pgg.geo.transforms import Rigid
from pgg.perception import (
    Disparity,
    StereoConfig,
    StereoRig,
    compute_disparity,
    lr_consistent,
    stereo_rectification,
)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"block_size": 4}, "block_size"),
    ({"block_size": 0}, "block_size"),
    ({"block_size": 33}, "block_size"),
    ({"num_disparities": 100}, "num_disparities"),
    ({"num_disparities": 0}, "num_disparities"),
    ({"num_disparities": 64.0}, "num_disparities"),
    ({"uniqueness_ratio": 101}, "uniqueness_ratio"),
    ({"speckle_window_size": -1}, "speckle_window_size"),
    ({"pre_filter_cap": 0}, "pre_filter_cap"),
    ({"p1": 100, "p2": 50}, "p2"),
    ({"p1": -3}, "p1"),
    ({"lr_max_diff_px": -1.0}, "lr_max_diff_px"),
    ({"mode": "bm"}, "mode"),
])
def test_config_rejects(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        StereoConfig(**kwargs)
    assert info.value.field == field


def test_mode_error_lists_valid_names() -> None:
    with pytest.raises(InvalidInput, match="hh, hh4, sgbm, sgbm_3way"):
        StereoConfig(mode="fast")


def test_default_penalties_follow_block_size() -> None:
    # OpenCV's usual P1 = 8 cn b^2, P2 = 32 cn b^2: b = 5 -> 200 / 800 grey, 600 / 2400 colour.
    assert StereoConfig(block_size=5).penalties(1) == (200, 800)
    assert StereoConfig(block_size=5).penalties(3) == (600, 2400)
    assert StereoConfig(block_size=3, p1=10, p2=20).penalties(3) == (10, 20)


_IMG = np.zeros((40, 200), dtype=np.uint8)


@pytest.mark.parametrize(("left", "right", "field"), [
    (_IMG, np.zeros((40, 199), dtype=np.uint8), "right"),
    (_IMG.astype(np.float32), _IMG, "left"),
    (_IMG, _IMG.astype(np.uint16), "right"),
    (np.zeros((0, 200), dtype=np.uint8), np.zeros((0, 200), dtype=np.uint8), "left"),
    (np.zeros((40, 200, 4), dtype=np.uint8), np.zeros((40, 200, 4), dtype=np.uint8), "left"),
    (_IMG.tolist(), _IMG, "left"),
    (np.zeros((40, 100), dtype=np.uint8), np.zeros((40, 100), dtype=np.uint8), "left"),
])
def test_compute_disparity_rejects(left: Any, right: Any, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        compute_disparity(left, right, StereoConfig(num_disparities=112))
    assert info.value.field == field


def test_synthetic_shift_recovered() -> None:
    # Random texture shifted by 7 px: every checked pixel has disparity 7.
    rng = np.random.default_rng(3)
    right = (rng.random((60, 160)) * 255).astype(np.uint8)
    left = np.roll(right, 7, axis=1)
    disp, valid = compute_disparity(left, right, StereoConfig(num_disparities=16, block_size=5))
    assert valid[:, 20:-5].mean() > 0.95
    core = disp[:, 20:-5][valid[:, 20:-5]]
    assert np.allclose(core, 7.0, atol=0.25)


def test_lr_consistent_hand_case() -> None:
    # One row, width 6. Left x=3 has dL=2 -> right x=1 with dR=2 (kept); left x=4 has
    # dL=2 -> right x=2 with dR=5 (|2-5| > 1, dropped); left x=5 has dL=1.4 -> round(3.6)
    # = 4 with dR=1 (kept, |1.4-1| <= 1); left x=0 has dL=1 -> x=-1, off-image (dropped).
    nan = np.nan
    d_left = np.array([[1.0, nan, nan, 2.0, 2.0, 1.4]], dtype=np.float32)
    d_right = np.array([[nan, 2.0, 5.0, nan, 1.0, nan]], dtype=np.float32)
    keep = lr_consistent(Disparity(d_left, np.isfinite(d_left)),
                         Disparity(d_right, np.isfinite(d_right)), 1.0)
    assert keep.tolist() == [[False, False, False, True, False, True]]


def _camera(**kw: Any) -> CameraModel:
    base: dict[str, Any] = {"width_px": 640, "height_px": 480, "fx_px": 500.0, "fy_px": 500.0,
                            "cx_px": 320.0, "cy_px": 240.0}
    base.update(kw)
    return CameraModel(**base)


def test_rectification_of_a_rectified_rig_is_identity() -> None:
    rig = StereoRig(_camera(), _camera(), Rigid(np.eye(3), np.array([-0.12, 0.0, 0.0])))
    rect = stereo_rectification(rig)
    assert rect.camera.fx_px == pytest.approx(500.0)
    assert rect.camera.stereo_baseline_m == pytest.approx(0.12)
    lx, ly, rx, ry = rect.maps
    cols, rows = np.meshgrid(np.arange(640), np.arange(480))
    for mx, my in ((lx, ly), (rx, ry)):
        assert np.abs(mx - cols).max() < 1e-3 and np.abs(my - rows).max() < 1e-3


def test_rectification_aligns_rows_and_matches_distortion_model() -> None:
    left = _camera(distortion=(-0.12, 0.03, 0.001, -0.0005, 0.0))
    right = _camera(fx_px=505.0, fy_px=503.0, cx_px=318.0, cy_px=243.0,
                    distortion=(-0.10, 0.02, -0.0008, 0.0004, 0.0))
    rot = rpy_to_matrix(0.01, -0.02, 0.015)[0]
    right_from_left = Rigid(rot, np.array([-0.2, 0.004, -0.003]))
    rect = stereo_rectification(StereoRig(left, right, right_from_left))
    cam = rect.camera
    assert cam.stereo_baseline_m == pytest.approx(np.linalg.norm([-0.2, 0.004, -0.003]))
    # Rectified-left pixels on a grid, at depth z, back to each original camera.
    u, v = np.meshgrid(np.arange(120, 521, 100), np.arange(100, 381, 70))
    u, v = u.ravel().astype(float), v.ravel().astype(float)
    z = np.linspace(2.0, 9.0, u.size)
    x_rect = np.column_stack([(u - cam.cx_px) / cam.fx_px * z,
                              (v - cam.cy_px) / cam.fy_px * z, z])
    x_left = x_rect @ rect.left_rotation  # R1^T applied to each row
    # The left remap table samples pgg's own distortion model's projection.
    src = left.project(x_left)
    lx, ly, _rx, _ry = rect.maps
    iu, iv = u.astype(int), v.astype(int)
    assert np.abs(lx[iv, iu] - src[:, 0]).max() < 0.02
    assert np.abs(ly[iv, iu] - src[:, 1]).max() < 0.02
    # In the rectified right view the same points lie on the same rows, at d = fx B / z.
    x_rr = right_from_left.apply(x_left) @ rect.right_rotation.T
    u_r = cam.fx_px * x_rr[:, 0] / x_rr[:, 2] + cam.cx_px
    v_r = cam.fy_px * x_rr[:, 1] / x_rr[:, 2] + cam.cy_px
    assert np.abs(v_r - v).max() < 1e-6
    baseline = cam.stereo_baseline_m
    assert baseline is not None
    assert np.allclose(u - u_r, cam.fx_px * baseline / x_rr[:, 2], atol=1e-6)


@pytest.mark.parametrize(("translation", "reason"), [
    ([0.12, 0.0, 0.0], "right of the left"),
    ([0.0, -0.12, 0.0], "vertical"),
])
def test_rectification_rejects_bad_rigs(translation: list[float], reason: str) -> None:
    rig = StereoRig(_camera(), _camera(), Rigid(np.eye(3), np.array(translation)))
    with pytest.raises(InvalidInput, match=reason) as info:
        stereo_rectification(rig)
    assert info.value.field == "right_from_left"


def test_rig_and_apply_check_sizes() -> None:
    with pytest.raises(InvalidInput) as info:
        StereoRig(_camera(), _camera(width_px=320), Rigid(np.eye(3), np.array([-0.1, 0, 0])))
    assert info.value.field == "right"
    rect = stereo_rectification(
        StereoRig(_camera(), _camera(), Rigid(np.eye(3), np.array([-0.1, 0.0, 0.0]))))
    img = np.zeros((480, 640), dtype=np.uint8)
    out_l, out_r = rect.apply(img, img)
    assert out_l.shape == out_r.shape == (480, 640) and out_l.dtype == np.uint8
    with pytest.raises(InvalidInput) as info:
        rect.apply(img, np.zeros((240, 320), dtype=np.uint8))
    assert info.value.field == "right"
