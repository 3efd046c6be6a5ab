"""disparity_to_depth, depth codecs and robust box / mask depth, on hand-worked cases."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pgg.errors import InvalidInput
from pgg.perception import (
    box_depth,
    decode_depth_png,
    depth_from_float32,
    depth_from_mm,
    depth_to_mm,
    disparity_to_depth,
    encode_depth_png,
    mask_depth,
)

nan = np.nan


def test_disparity_to_depth_hand_worked() -> None:
    # z = fx B / d = 700 * 0.12 / d = 84 / d: d = 42 -> 2 m, 84 -> 1 m, 8.4 -> 10 m.
    disp = np.array([[42.0, 84.0, 8.4], [0.0, -1.0, nan]], dtype=np.float32)
    z = disparity_to_depth(disp, 700.0, 0.12)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z[0], [2.0, 1.0, 10.0], rtol=1e-6)
    assert np.all(np.isnan(z[1]))


@pytest.mark.parametrize(("fx", "b", "field"), [(0.0, 0.1, "fx_px"), (700.0, -0.1, "baseline_m"),
                                                 (nan, 0.1, "fx_px")])
def test_disparity_to_depth_rejects(fx: float, b: float, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        disparity_to_depth(np.ones((2, 2)), fx, b)
    assert info.value.field == field


def test_mm_codecs_round_trip() -> None:
    depth = np.array([[1.5, 0.0], [nan, 65.535]])
    mm = depth_to_mm(depth)
    assert mm.dtype == np.uint16 and mm.tolist() == [[1500, 0], [0, 65535]]
    back = decode_depth_png(encode_depth_png(depth))
    np.testing.assert_allclose(back, [[1.5, nan], [nan, 65.535]], rtol=1e-6)
    np.testing.assert_allclose(depth_from_mm(np.array([[250]], dtype=np.uint16)), [[0.25]])
    with pytest.raises(InvalidInput, match=r"65\.535"):
        depth_to_mm(np.array([[70.0]]))
    with pytest.raises(InvalidInput) as info:
        depth_from_mm(np.array([[250]], dtype=np.int32))  # type: ignore[arg-type]
    assert info.value.field == "depth_mm"
    with pytest.raises(InvalidInput) as info:
        decode_depth_png(b"not a png")
    assert info.value.field == "depth_png"


def test_depth_from_float32_masks_unknown() -> None:
    out = depth_from_float32(np.array([[2.0, 0.0, -1.0, np.inf]], dtype=np.float32))
    assert out[0, 0] == 2.0 and np.all(np.isnan(out[0, 1:]))
    with pytest.raises(InvalidInput):
        depth_from_float32(np.array([[2]], dtype=np.uint16))


def _ramp() -> np.ndarray:
    # depth[r, c] = 10 r + c metres on a 10 x 10 image; rows 0-1 hold a far background.
    rows, cols = np.mgrid[0:10, 0:10]
    depth = (10.0 * rows + cols).astype(np.float32)
    depth[:2] = 500.0
    return depth


@pytest.mark.parametrize(("box", "expected"), [
    # w = h = 8 -> core [2, 6]: pixel centres 2..6 in both axes, median at (4, 4) = 44.
    ((0.0, 0.0, 8.0, 8.0), 44.0),
    # core [4.3, 4.5] holds no pixel centre -> the pixel nearest the centre (4.4 -> 4): 44.
    ((4.2, 4.2, 4.6, 4.6), 44.0),
    # partly off-image: w = h = 16 -> core [-6, 2] -> rows/cols 0..2, clipped; the 9 values
    # are 500 x 6 (rows 0-1) and 20, 21, 22 -> median 500.
    ((-10.0, -10.0, 6.0, 6.0), 500.0),
    # core [5, 7] x [5, 7] -> rows 5..7, cols 5..7 -> median 10 * 6 + 6 = 66.
    ((3.0, 3.0, 9.0, 9.0), 66.0),
])
def test_box_depth_hand_worked(box: tuple[float, ...], expected: float) -> None:
    assert box_depth(_ramp(), [box])[0] == pytest.approx(expected)


def test_box_depth_ignores_invalid_and_returns_nan_when_none() -> None:
    depth = _ramp()
    depth[4, 2:7] = nan  # core rows 2..6, cols 2..6 -> row 4 gone
    depth[6, 2:7] = 0.0  # and row 6 (0 = unknown)
    # left: rows 2, 3, 5 -> [22..26, 32..36, 52..56] -> median 34.
    out = box_depth(depth, np.array([[0.0, 0.0, 8.0, 8.0], [20.0, 20.0, 30.0, 30.0]]))
    assert out[0] == pytest.approx(34.0)
    assert np.isnan(out[1])  # off-image
    depth[:] = nan
    assert np.isnan(box_depth(depth, [(0.0, 0.0, 8.0, 8.0)])[0])
    assert box_depth(depth, np.zeros((0, 4))).shape == (0,)


@pytest.mark.parametrize(("depth", "boxes", "field"), [
    (np.zeros((4, 4)), [(0.0, 0.0, 1.0)], "boxes_xyxy"),
    (np.zeros((4, 4)), [(2.0, 0.0, 1.0, 3.0)], "boxes_xyxy"),
    (np.zeros((4, 4)), [(0.0, 0.0, nan, 3.0)], "boxes_xyxy"),
    (np.zeros(4), [(0.0, 0.0, 1.0, 3.0)], "depth"),
    (np.zeros((0, 4)), [(0.0, 0.0, 1.0, 3.0)], "depth"),
])
def test_box_depth_rejects(depth: Any, boxes: Any, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        box_depth(depth, boxes)
    assert info.value.field == field


def test_mask_depth() -> None:
    depth = _ramp()
    masks = np.zeros((2, 10, 10), dtype=bool)
    masks[0, 5, 3:6] = True  # 53, 54, 55 -> 54
    masks[0, 2, 9] = True  # 29 -> median of 29, 53, 54, 55 = 53.5
    out = mask_depth(depth, masks)
    assert out[0] == pytest.approx(53.5) and np.isnan(out[1])
    with pytest.raises(InvalidInput) as info:
        mask_depth(depth, np.zeros((1, 9, 10), dtype=bool))
    assert info.value.field == "masks"
