"""Input checks and image transforms shared by the model adapters.

Images are uint8 RGB ``(H, W, 3)``; boxes are ``(x0, y0, x1, y1)`` pixels of
the image passed in. A bad image or box is :class:`pgg.errors.InvalidInput`
naming the field.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

Float32Array = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def as_rgb(image: npt.ArrayLike, field: str = "image_rgb") -> UInt8Array:
    """``image`` as uint8 ``(H, W, 3)``, or InvalidInput naming ``field`` and what it got."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3 or arr.size == 0:
        raise InvalidInput(field, f"expected uint8 (H, W, 3) RGB, got {arr.dtype} "
                                  f"{tuple(arr.shape)}")
    return arr


def as_boxes(boxes: npt.ArrayLike, field: str = "boxes_xyxy") -> FloatArray:
    """``boxes`` as finite float64 ``(K, 4)`` with x1 > x0, y1 > y0; ``[]`` gives (0, 4)."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 4))
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise InvalidInput(field, f"expected shape (K, 4), got {tuple(arr.shape)}")
    bad = ~np.isfinite(arr).all(axis=1) | (arr[:, 2] <= arr[:, 0]) | (arr[:, 3] <= arr[:, 1])
    if bad.any():
        raise InvalidInput(f"{field}[{int(np.flatnonzero(bad)[0])}]",
                           "must be finite with x1 > x0 and y1 > y0")
    return arr


def normalize_chw(image: UInt8Array, mean: Sequence[float], std: Sequence[float]) -> Float32Array:
    """``(x - mean) / std`` per channel of a uint8 ``(H, W, 3)`` image -> float32 ``(3, H, W)``.

    ``mean``/``std`` are on the 0..255 scale.
    """
    x = (image.astype(np.float32) - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def _resize(image: UInt8Array, hw: tuple[int, int]) -> UInt8Array:
    """Bilinear resize of a uint8 image to ``hw = (h, w)`` (no copy when already there)."""
    if image.shape[:2] == hw:
        return image
    return np.asarray(cv2.resize(image, (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR),
                      dtype=np.uint8)
