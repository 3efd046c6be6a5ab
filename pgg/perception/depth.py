"""Depth maps: disparity -> metric depth, depth-image codecs, robust depth per box or mask.

A depth map here is (H, W) float32 metres along the optical axis (z), NaN
where unknown. On the wire depth arrives either as a uint16 PNG in
millimetres (0 = unknown, the ROS / RealSense convention) or as float32 metres.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.perception.image_files import HeaderError, decode_file, image_header

Float32Array = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_MM_PER_M = 1000.0
_UINT16_MAX_MM = 65535
CORE_FRACTION = 0.5  # side fraction of a box whose depths are sampled (its central 50 %)


def disparity_to_depth(disparity_px: npt.ArrayLike, fx_px: float,
                       baseline_m: float) -> Float32Array:
    """Depth ``z = fx B / d`` (H, W) float32 metres from disparity pixels.

    Args:
        disparity_px: disparity of the rectified left image, pixels; NaN, inf and
            ``d <= 0`` are invalid.
        fx_px: rectified focal length, pixels (> 0).
        baseline_m: stereo baseline, metres (> 0).

    Returns:
        Depth with NaN at every invalid disparity.

    Raises:
        InvalidInput: non-numeric disparity, or ``fx_px`` / ``baseline_m`` <= 0.
    """
    for name, value in (("fx_px", fx_px), ("baseline_m", baseline_m)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
            raise InvalidInput(name, f"must be a finite number > 0, got {value!r}")
    try:
        disp = np.asarray(disparity_px, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("disparity_px", "must be numeric") from exc
    valid = np.isfinite(disp) & (disp > 0.0)
    depth = np.full(disp.shape, np.nan, dtype=np.float32)
    depth[valid] = np.float32(fx_px * baseline_m) / disp[valid]
    return depth


def depth_from_mm(depth_mm: npt.NDArray[np.uint16]) -> Float32Array:
    """uint16 millimetres (0 = unknown) -> float32 metres (NaN = unknown)."""
    arr = np.asarray(depth_mm)
    if arr.dtype != np.uint16:
        raise InvalidInput("depth_mm", f"must be uint16 millimetres, got {arr.dtype}")
    depth = arr.astype(np.float32) / np.float32(_MM_PER_M)
    depth[arr == 0] = np.nan
    return depth


def depth_to_mm(depth_m: npt.ArrayLike) -> npt.NDArray[np.uint16]:
    """float metres (NaN / <= 0 = unknown) -> uint16 millimetres, rounded, 0 = unknown.

    Raises:
        InvalidInput: a depth beyond 65.535 m, which uint16 mm cannot hold.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    known = np.isfinite(depth) & (depth > 0.0)
    mm = np.zeros(depth.shape, dtype=np.uint16)
    values = np.rint(depth[known] * _MM_PER_M)
    if values.size and values.max() > _UINT16_MAX_MM:
        raise InvalidInput("depth_m", f"{values.max() / _MM_PER_M:.3f} m exceeds the uint16 "
                                      "millimetre range (65.535 m)")
    mm[known] = values.astype(np.uint16)
    return mm


def decode_depth_png(data: bytes) -> Float32Array:
    """A uint16 millimetre PNG -> (H, W) float32 metres (NaN = unknown).

    The header is checked first (a PNG, one 16-bit channel): nothing else is decoded.

    Raises:
        InvalidInput: bytes that are not a single-channel 16-bit PNG.
    """
    try:
        header = image_header(data)
    except HeaderError as exc:
        raise InvalidInput("depth_png", f"cannot decode image bytes: {exc}") from exc
    if header.format != "png" or header.channels != 1 or header.bit_depth != 16:
        raise InvalidInput("depth_png", f"expected a single-channel uint16 PNG, got a "
                                        f"{header.bit_depth}-bit {header.format} of "
                                        f"{header.channels} channel(s)")
    image = decode_file(data, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InvalidInput("depth_png", "cannot decode image bytes")
    if image.ndim != 2 or image.dtype != np.uint16:
        raise InvalidInput("depth_png", f"expected a single-channel uint16 PNG, got "
                                        f"{image.dtype} shape {image.shape}")
    return depth_from_mm(np.asarray(image, dtype=np.uint16))


def encode_depth_png(depth_m: npt.ArrayLike) -> bytes:
    """(H, W) metres -> uint16 millimetre PNG bytes (see :func:`depth_to_mm`)."""
    mm = depth_to_mm(depth_m)
    if mm.ndim != 2:
        raise InvalidInput("depth_m", f"expected shape (H, W), got {mm.shape}")
    ok, buf = cv2.imencode(".png", mm)
    if not ok:
        raise InvalidInput("depth_m", "PNG encoding failed")
    return bytes(buf.tobytes())


def depth_from_float32(depth: npt.ArrayLike) -> Float32Array:
    """float metres as sent -> float32 metres with NaN for non-finite or <= 0 values."""
    arr = np.asarray(depth)
    if arr.dtype.kind != "f":
        raise InvalidInput("depth", f"must be floating-point metres, got {arr.dtype}")
    out = arr.astype(np.float32)
    out[~(np.isfinite(out) & (out > 0.0))] = np.nan
    return out


def _check_depth(depth: npt.ArrayLike) -> Float32Array:
    arr = np.asarray(depth, dtype=np.float32)
    if arr.ndim != 2 or arr.size == 0:
        raise InvalidInput("depth", f"expected a non-empty (H, W) map, got shape {arr.shape}")
    return arr


def box_depth(depth: npt.ArrayLike, boxes_xyxy: npt.ArrayLike) -> FloatArray:
    """Median valid depth over the central 50 % (per side) of each box.

    The core of box ``(x0, y0, x1, y1)`` is ``[x0 + w/4, x1 - w/4] x [y0 + h/4,
    y1 - h/4]``; the pixels whose centres (integer coordinates, OpenCV
    convention) lie in it, clipped to the image, are sampled. A core holding no
    pixel centre falls back to the pixel nearest the box centre. The core keeps
    background at the box edges out; the median rejects the rest.

    Args:
        depth: (H, W) metres, NaN / inf / <= 0 unknown.
        boxes_xyxy: (N, 4) pixels, ``x1 > x0``, ``y1 > y0``.

    Returns:
        (N,) metres; NaN where the core holds no valid depth or lies off-image.

    Raises:
        InvalidInput: ``depth`` not (H, W); ``boxes_xyxy`` not (N, 4), non-finite
            or inverted (the reason names the index).
    """
    dmap = _check_depth(depth)
    try:
        boxes = np.asarray(boxes_xyxy, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("boxes_xyxy", "must be numeric, shape (N, 4)") from exc
    if boxes.shape == (4,):
        boxes = boxes[None, :]
    elif boxes.size == 0:
        boxes = np.zeros((0, 4))
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise InvalidInput("boxes_xyxy", f"expected shape (N, 4), got {boxes.shape}")
    if not np.all(np.isfinite(boxes)):
        bad = int(np.flatnonzero(~np.isfinite(boxes).all(axis=1))[0])
        raise InvalidInput("boxes_xyxy", f"NaN/inf at index {bad}")
    inverted = (boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1])
    if np.any(inverted):
        raise InvalidInput("boxes_xyxy", f"needs x1 > x0 and y1 > y0 at index "
                                         f"{int(np.flatnonzero(inverted)[0])}")
    height, width = dmap.shape
    margin = (1.0 - CORE_FRACTION) / 2.0
    w = boxes[:, 2] - boxes[:, 0]
    h = boxes[:, 3] - boxes[:, 1]
    c0 = np.ceil(boxes[:, 0] + margin * w)
    c1 = np.floor(boxes[:, 2] - margin * w)
    r0 = np.ceil(boxes[:, 1] + margin * h)
    r1 = np.floor(boxes[:, 3] - margin * h)
    empty = (c1 < c0) | (r1 < r0)
    cx = np.rint((boxes[:, 0] + boxes[:, 2]) / 2.0)
    cy = np.rint((boxes[:, 1] + boxes[:, 3]) / 2.0)
    c0, c1 = np.where(empty, cx, c0), np.where(empty, cx, c1)
    r0, r1 = np.where(empty, cy, r0), np.where(empty, cy, r1)
    c0 = np.clip(c0, 0, width).astype(np.intp)
    c1 = np.clip(c1 + 1, 0, width).astype(np.intp)
    r0 = np.clip(r0, 0, height).astype(np.intp)
    r1 = np.clip(r1 + 1, 0, height).astype(np.intp)
    out = np.full(boxes.shape[0], np.nan)
    # One slice per box: boxes per frame are few and their cores differ in size.
    for i in range(boxes.shape[0]):
        core = dmap[r0[i]:r1[i], c0[i]:c1[i]]
        good = core[np.isfinite(core) & (core > 0.0)]
        if good.size:
            out[i] = float(np.median(good))
    return out


def mask_depth(depth: npt.ArrayLike, masks: npt.ArrayLike) -> FloatArray:
    """Median valid depth under each mask.

    Args:
        depth: (H, W) metres, NaN / inf / <= 0 unknown.
        masks: (N, H, W) bool (or (H, W) for one mask).

    Returns:
        (N,) metres; NaN where a mask covers no valid depth.

    Raises:
        InvalidInput: shapes that do not match.
    """
    dmap = _check_depth(depth)
    marr = np.asarray(masks)
    if marr.ndim == 2:
        marr = marr[None]
    if marr.ndim != 3 or marr.shape[1:] != dmap.shape:
        raise InvalidInput("masks", f"expected shape (N, {dmap.shape[0]}, {dmap.shape[1]}), "
                                    f"got {marr.shape}")
    good_depth = np.isfinite(dmap) & (dmap > 0.0)
    out = np.full(marr.shape[0], np.nan)
    for i in range(marr.shape[0]):
        values = dmap[marr[i].astype(bool) & good_depth]
        if values.size:
            out[i] = float(np.median(values))
    return out
