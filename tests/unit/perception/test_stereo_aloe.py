"""StereoSGBM on the real Middlebury 2006 Aloe pair against its ground-truth disparity.

Reference (data README, plain OpenCV SGBM, numDisparities 224, blockSize 5):
median absolute error 0.25 px, 3.8 % of pixels off by > 2 px, 71 % coverage.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from pgg.perception import Disparity, StereoConfig, compute_disparity

ALOE = Path(__file__).resolve().parents[2] / "data" / "stereo" / "aloe"


def _read(name: str, flags: int = cv2.IMREAD_COLOR) -> npt.NDArray[np.uint8]:
    image = cv2.imread(str(ALOE / name), flags)
    assert image is not None, f"missing test image {name}"
    return image


@pytest.fixture(scope="module")
def aloe() -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
    gt = _read("aloeGT.png", cv2.IMREAD_UNCHANGED).astype(np.float32)
    return _read("aloeL.jpg"), _read("aloeR.jpg"), gt


def _score(result: Disparity, gt: npt.NDArray[np.float32]) -> tuple[float, float, float]:
    known = gt > 0  # 0 = unknown in the ground truth
    scored = result.valid & known
    err = np.abs(result.disparity_px[scored] - gt[scored])
    return float(np.median(err)), float(np.mean(err > 2.0)), float(scored.sum() / known.sum())


@pytest.fixture(scope="module")
def scores(aloe: tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8], npt.NDArray[np.float32]]
           ) -> dict[str, tuple[float, float, float]]:
    left, right, gt = aloe
    out = {}
    for name, lr in (("lr", 1.0), ("no_lr", None)):
        cfg = StereoConfig(num_disparities=224, block_size=5, lr_max_diff_px=lr)
        out[name] = _score(compute_disparity(left, right, cfg), gt)
    return out


def test_aloe_accuracy_and_coverage(scores: dict[str, tuple[float, float, float]]) -> None:
    median_err, _frac_bad, coverage = scores["lr"]
    assert median_err <= 0.5
    assert coverage > 0.60


def test_lr_check_removes_gross_errors(scores: dict[str, tuple[float, float, float]]) -> None:
    _, bad_lr, cov_lr = scores["lr"]
    _, bad_plain, cov_plain = scores["no_lr"]
    assert bad_lr < bad_plain
    assert cov_lr < cov_plain  # it works by rejecting pixels, never by adding them


def test_invalid_pixels_are_nan_and_masked(
        aloe: tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8], npt.NDArray[np.float32]]
) -> None:
    left, right, _ = aloe
    small_l = cv2.resize(left, (320, 278), interpolation=cv2.INTER_AREA)
    small_r = cv2.resize(right, (320, 278), interpolation=cv2.INTER_AREA)
    disp, valid = compute_disparity(small_l, small_r, StereoConfig(num_disparities=64))
    assert disp.dtype == np.float32 and disp.shape == valid.shape == (278, 320)
    assert np.all(np.isnan(disp[~valid]))
    assert np.all(disp[valid] >= 0.0) and np.all(disp[valid] < 64.0)
    assert 0.5 < valid.mean() < 1.0
