"""Stereo disparity without learned weights: OpenCV StereoSGBM plus a left-right check.

Input is a *rectified* pair (epipolar lines are image rows; a left pixel
``(x, y)`` matches the right pixel ``(x - d, y)``, ``d >= 0``). An unrectified
pair with a known stereo extrinsic is first brought there with
:func:`stereo_rectification` (``cv2.stereoRectify`` + ``initUndistortRectifyMap``)
and :meth:`StereoRectification.apply`.

Disparities are float32 pixels in the left image; invalid pixels (no match,
rejected by SGBM's uniqueness / speckle filters, or failing the left-right
consistency check) are NaN and False in the valid mask.

The right-view disparity for the left-right check comes from the same matcher
run on the horizontally flipped, swapped pair (``cv2.ximgproc`` is not part of
opencv-python-headless): flipping turns the right image into a "left" image
whose matches lie at positive disparity in the flipped left image. Both
matcher runs pad the image start by the search range (``StereoConfig.pad_border``)
because SGBM leaves that band unmatched.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo.camera import CameraModel
from pgg.geo.transforms import Rigid

Float32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
UInt8Array = npt.NDArray[np.uint8]

#: SGBM variants by name: full 8-direction ``hh`` is slower and a little better,
#: ``sgbm_3way`` is the multi-threaded fast path.
SGBM_MODES: dict[str, int] = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}

_FIXED_POINT = 16.0  # StereoSGBM returns int16 disparities with 4 fractional bits


@dataclass(frozen=True)
class StereoConfig:
    """StereoSGBM and post-filter parameters.

    Attributes:
        num_disparities: search range in pixels (> 0, multiple of 16); must
            cover the nearest object's disparity ``fx B / z_min``. Larger costs
            time linearly and widens the unmatched left border.
        block_size: odd matching window side (1..31); small keeps edges sharp,
            large smooths noise in weak texture.
        min_disparity: smallest disparity searched, pixels (0 for a standard
            rectified rig; negative if principal points differ).
        p1, p2: SGM smoothness penalties for a 1-px and a larger disparity
            change; None gives OpenCV's usual ``8 cn b^2`` and ``32 cn b^2``
            (``cn`` channels, ``b`` block size). Larger is smoother. ``p2 > p1``.
        uniqueness_ratio: percent margin (0..100) by which the best cost must
            beat the second best; higher rejects more ambiguous pixels.
        speckle_window_size: largest blob (pixels) of disparity treated as
            speckle and invalidated; 0 disables the filter.
        speckle_range: largest disparity variation (pixels) inside a connected
            blob for the speckle filter.
        pre_filter_cap: clip of the x-derivative pre-filter (1..63).
        lr_max_diff_px: largest ``|dL(x) - dR(x - dL(x))|`` in pixels kept by
            the left-right check; None disables it (and halves the run time).
        mode: one of :data:`SGBM_MODES`.
        pad_border: SGBM leaves the leftmost ``min_disparity + num_disparities``
            columns unmatched; True pads that many replicated columns on the
            left first, so those columns get the disparities that fit inside the
            image (~15 % more coverage on Aloe at full width; costs
            ``(W + N) / W`` time). The right view of the left-right check is
            always padded, or the left image's right edge could not be checked.

    Raises:
        InvalidInput: at construction, naming the offending field.
    """

    num_disparities: int = 128
    block_size: int = 5
    min_disparity: int = 0
    p1: int | None = None
    p2: int | None = None
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    pre_filter_cap: int = 63
    lr_max_diff_px: float | None = 1.0
    mode: str = "sgbm"
    pad_border: bool = True

    def __post_init__(self) -> None:
        for name in ("num_disparities", "block_size", "min_disparity", "uniqueness_ratio",
                     "speckle_window_size", "speckle_range", "pre_filter_cap"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise InvalidInput(name, f"must be an integer, got {type(value).__name__}")
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise InvalidInput("num_disparities",
                               f"must be a positive multiple of 16, got {self.num_disparities}")
        if not 1 <= self.block_size <= 31 or self.block_size % 2 == 0:
            raise InvalidInput("block_size", f"must be odd, 1..31, got {self.block_size}")
        if not 0 <= self.uniqueness_ratio <= 100:
            raise InvalidInput("uniqueness_ratio",
                               f"must be a percentage 0..100, got {self.uniqueness_ratio}")
        for name in ("speckle_window_size", "speckle_range"):
            if getattr(self, name) < 0:
                raise InvalidInput(name, f"must be >= 0, got {getattr(self, name)}")
        if not 1 <= self.pre_filter_cap <= 63:
            raise InvalidInput("pre_filter_cap", f"must be 1..63, got {self.pre_filter_cap}")
        for name in ("p1", "p2"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                      or value <= 0):
                raise InvalidInput(name, f"must be a positive integer or None, got {value!r}")
        if self.p1 is not None and self.p2 is not None and self.p2 <= self.p1:
            raise InvalidInput("p2", f"must exceed p1 ({self.p1}), got {self.p2}")
        lr = self.lr_max_diff_px
        if lr is not None and (isinstance(lr, bool) or not isinstance(lr, int | float)
                               or not lr >= 0.0):
            raise InvalidInput("lr_max_diff_px", f"must be >= 0 pixels or None, got {lr!r}")
        if self.mode not in SGBM_MODES:
            raise InvalidInput("mode", f"unknown SGBM mode {self.mode!r}; valid: "
                                       f"{', '.join(sorted(SGBM_MODES))}")

    def penalties(self, channels: int) -> tuple[int, int]:
        """``(P1, P2)`` for images with ``channels`` channels."""
        area = channels * self.block_size * self.block_size
        p1 = self.p1 if self.p1 is not None else 8 * area
        p2 = self.p2 if self.p2 is not None else 32 * area
        if p2 <= p1:
            raise InvalidInput("p2", f"must exceed P1 ({p1}), got {p2}")
        return p1, p2


class Disparity(NamedTuple):
    """Left-image disparity (H, W) float32 pixels (NaN where invalid) and its valid mask."""

    disparity_px: Float32Array
    valid: BoolArray


def _check_image(image: object, name: str) -> UInt8Array:
    if not isinstance(image, np.ndarray):
        raise InvalidInput(name, f"must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InvalidInput(name, f"must be uint8, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise InvalidInput(name, f"expected shape (H, W) or (H, W, 3), got {image.shape}")
    if image.size == 0:
        raise InvalidInput(name, f"is empty, shape {image.shape}")
    return np.ascontiguousarray(image)


def _matcher(config: StereoConfig, channels: int) -> cv2.StereoSGBM:
    p1, p2 = config.penalties(channels)
    return cv2.StereoSGBM.create(
        minDisparity=config.min_disparity, numDisparities=config.num_disparities,
        blockSize=config.block_size, P1=p1, P2=p2,
        disp12MaxDiff=-1,  # our own left-right check below, on both full views
        preFilterCap=config.pre_filter_cap, uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=config.speckle_window_size, speckleRange=config.speckle_range,
        mode=SGBM_MODES[config.mode])


def _raw_to_float(raw: npt.NDArray[np.int16], config: StereoConfig) -> Disparity:
    valid = raw >= config.min_disparity * _FIXED_POINT
    disp = (raw.astype(np.float32) / np.float32(_FIXED_POINT)).astype(np.float32)
    disp[~valid] = np.nan
    return Disparity(disp, valid)


def _match(matcher: cv2.StereoSGBM, left: UInt8Array, right: UInt8Array,
           config: StereoConfig, pad: bool) -> Disparity:
    if not pad:
        return _raw_to_float(np.asarray(matcher.compute(left, right), dtype=np.int16), config)
    n = max(config.min_disparity + config.num_disparities, 0)
    padded = [cv2.copyMakeBorder(img, 0, 0, n, 0, cv2.BORDER_REPLICATE) for img in (left, right)]
    raw = np.asarray(matcher.compute(padded[0], padded[1]), dtype=np.int16)
    return _raw_to_float(np.ascontiguousarray(raw[:, n:]), config)


def compute_disparity(left: npt.NDArray[np.uint8], right: npt.NDArray[np.uint8],
                      config: StereoConfig | None = None) -> Disparity:
    """Disparity of the left view of a rectified pair, with a left-right check.

    Args:
        left, right: rectified images, uint8, (H, W) grey or (H, W, 3) colour,
            same shape. Colour costs ~25 % more time for slightly better matches.
        config: matcher parameters; defaults to :class:`StereoConfig`.

    Returns:
        ``Disparity(disparity_px, valid)``: (H, W) float32 pixels, NaN where
        invalid, and the (H, W) bool mask of valid pixels.

    Raises:
        InvalidInput: a non-array, non-uint8, empty or wrongly shaped image
            (``left`` / ``right``), mismatched shapes, or an image narrower than
            the disparity search range.
    """
    cfg = config if config is not None else StereoConfig()
    lft = _check_image(left, "left")
    rgt = _check_image(right, "right")
    if lft.shape != rgt.shape:
        raise InvalidInput("right", f"shape {rgt.shape} differs from left {lft.shape}")
    width = lft.shape[1]
    if width <= cfg.min_disparity + cfg.num_disparities:
        raise InvalidInput("left", f"width {width} px must exceed min_disparity + "
                                   f"num_disparities ({cfg.min_disparity + cfg.num_disparities})")
    channels = 1 if lft.ndim == 2 else 3
    matcher = _matcher(cfg, channels)
    result = _match(matcher, lft, rgt, cfg, cfg.pad_border)
    if cfg.lr_max_diff_px is None:
        return result
    flipped = _match(matcher, np.ascontiguousarray(rgt[:, ::-1]),
                     np.ascontiguousarray(lft[:, ::-1]), cfg, pad=True)
    right_view = Disparity(np.ascontiguousarray(flipped.disparity_px[:, ::-1]),
                           np.ascontiguousarray(flipped.valid[:, ::-1]))
    valid = lr_consistent(result, right_view, cfg.lr_max_diff_px)
    disp = result.disparity_px.copy()
    disp[~valid] = np.nan
    return Disparity(disp, valid)


def lr_consistent(left_view: Disparity, right_view: Disparity, max_diff_px: float) -> BoolArray:
    """Valid mask of pixels whose left and right disparities agree.

    A left pixel ``x`` with disparity ``dL`` is kept when the right view's
    disparity at ``round(x - dL)`` is valid and within ``max_diff_px`` of ``dL``.

    Args:
        left_view: disparity of the left image (H, W).
        right_view: disparity of the right image (H, W), same convention (>= 0).
        max_diff_px: tolerance, pixels.
    """
    d_left, valid_left = left_view
    d_right, valid_right = right_view
    width = d_left.shape[1]
    cols = np.arange(width, dtype=np.float32)[None, :]
    with np.errstate(invalid="ignore"):
        target = np.rint(cols - np.where(valid_left, d_left, 0.0)).astype(np.intp)
    inside = (target >= 0) & (target < width)
    target = np.clip(target, 0, width - 1)
    d_match = np.take_along_axis(d_right, target, axis=1)
    ok_match = np.take_along_axis(valid_right, target, axis=1)
    keep = valid_left & inside & ok_match
    keep[keep] = np.abs(d_left[keep] - d_match[keep]) <= max_diff_px
    result: BoolArray = keep
    return result


@dataclass(frozen=True)
class StereoRig:
    """Two calibrated cameras and the transform between them.

    Attributes:
        left, right: intrinsics and distortion of each camera (same image size).
        right_from_left: maps points from the left optical frame to the right
            one, ``x_r = R x_l + t`` (OpenCV's ``stereoRectify`` ``R, T``); for a
            right camera ``B`` metres to the right, ``t = (-B, 0, 0)``.
    """

    left: CameraModel
    right: CameraModel
    right_from_left: Rigid

    def __post_init__(self) -> None:
        if (self.left.width_px, self.left.height_px) != (self.right.width_px,
                                                         self.right.height_px):
            raise InvalidInput("right", f"image size {self.right.width_px}x"
                                        f"{self.right.height_px} differs from left "
                                        f"{self.left.width_px}x{self.left.height_px}")


@dataclass(frozen=True)
class StereoRectification:
    """Remap tables that rectify one rig, and the rectified left camera.

    Attributes:
        camera: the rectified left camera (no distortion, ``stereo_baseline_m``
            set); disparity from the rectified pair converts to depth with its
            ``fx_px`` and baseline.
        maps: ``(left_x, left_y, right_x, right_y)`` float32 (H, W): the source
            pixel sampled for each rectified pixel.
        left_rotation, right_rotation: (3, 3) rotations from each original
            optical frame to its rectified frame (``R1``, ``R2`` of OpenCV).
    """

    camera: CameraModel
    maps: tuple[Float32Array, Float32Array, Float32Array, Float32Array] = field(repr=False)
    left_rotation: npt.NDArray[np.float64] = field(repr=False)
    right_rotation: npt.NDArray[np.float64] = field(repr=False)

    def apply(self, left: npt.NDArray[np.uint8],
              right: npt.NDArray[np.uint8]) -> tuple[UInt8Array, UInt8Array]:
        """Rectify one image pair (bilinear); pixels outside the source are 0."""
        lft = _check_image(left, "left")
        rgt = _check_image(right, "right")
        size = (self.camera.height_px, self.camera.width_px)
        for name, img in (("left", lft), ("right", rgt)):
            if img.shape[:2] != size:
                raise InvalidInput(name, f"image is {img.shape[1]}x{img.shape[0]}, rig "
                                         f"expects {size[1]}x{size[0]}")
        lx, ly, rx, ry = self.maps
        out_l = np.asarray(cv2.remap(lft, lx, ly, cv2.INTER_LINEAR), dtype=np.uint8)
        out_r = np.asarray(cv2.remap(rgt, rx, ry, cv2.INTER_LINEAR), dtype=np.uint8)
        return out_l, out_r


def stereo_rectification(rig: StereoRig, alpha: float = 0.0) -> StereoRectification:
    """Rectification of a horizontal rig (``cv2.stereoRectify``, zero-disparity flag).

    Build once per rig and reuse: the remap tables cost far more than applying them.

    Args:
        rig: the two cameras and ``right_from_left``.
        alpha: 0 crops to valid pixels only, 1 keeps every source pixel (with
            black borders); in between trades field of view for border.

    Raises:
        InvalidInput: ``rig.right_from_left`` that puts the right camera left of,
            above or below the left one (vertical rigs are not supported).
    """
    if not 0.0 <= alpha <= 1.0:
        raise InvalidInput("alpha", f"must be 0..1, got {alpha}")
    size = (rig.left.width_px, rig.left.height_px)
    k1, d1 = rig.left.matrix, np.asarray(rig.left.distortion, dtype=np.float64)
    k2, d2 = rig.right.matrix, np.asarray(rig.right.distortion, dtype=np.float64)
    rot = np.asarray(rig.right_from_left.rotation, dtype=np.float64)
    trans = np.asarray(rig.right_from_left.translation, dtype=np.float64).reshape(3, 1)
    r1, r2, p1, p2, _q, _roi1, _roi2 = cv2.stereoRectify(
        k1, d1, k2, d2, size, rot, trans, flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
    fx = float(p1[0, 0])
    if abs(p2[1, 3]) > abs(p2[0, 3]):
        raise InvalidInput("right_from_left", "vertical stereo rig; only horizontal rigs "
                                              "are supported")
    if p2[0, 3] >= 0.0:
        raise InvalidInput("right_from_left", "the right camera must lie to the right of the "
                                              "left one (translation x < 0)")
    baseline_m = float(-p2[0, 3] / p2[0, 0])
    lx, ly = cv2.initUndistortRectifyMap(k1, d1, r1, p1, size, cv2.CV_32FC1)
    rx, ry = cv2.initUndistortRectifyMap(k2, d2, r2, p2, size, cv2.CV_32FC1)
    camera = CameraModel(width_px=size[0], height_px=size[1], fx_px=fx,
                         fy_px=float(p1[1, 1]), cx_px=float(p1[0, 2]), cy_px=float(p1[1, 2]),
                         stereo_baseline_m=baseline_m)
    maps = tuple(np.asarray(m, dtype=np.float32) for m in (lx, ly, rx, ry))
    return StereoRectification(camera=camera, maps=(maps[0], maps[1], maps[2], maps[3]),
                               left_rotation=np.asarray(r1, dtype=np.float64),
                               right_rotation=np.asarray(r2, dtype=np.float64))
