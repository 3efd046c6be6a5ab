"""People detection without learned weights of our own: OpenCV's HOG + linear SVM.

The detector is Dalal and Triggs' (CVPR 2005) 64x128 HOG window with the linear
SVM that ships inside OpenCV (``HOGDescriptor_getDefaultPeopleDetector``,
trained on INRIA Person). It finds upright, mostly unoccluded pedestrians whose
window is at least 128 px tall in the image it runs on, i.e. people roughly
96 px tall or more; smaller people are missed (downscaling for speed raises
that limit by the same factor).

Boxes: ``(N, 4)`` float64 ``(x0, y0, x1, y1)`` pixels of the *input* image,
as OpenCV's ``Rect`` gives them (``x1 = x + w``), clipped to ``[0, W] x [0, H]``. Each
detection window holds about 16 px of margin around the person on every side
(Dalal and Triggs, section 3); with ``trim_margin`` the box is shrunk by that
share (1/4 of the width per side, 1/8 of the height per side) so that its
bottom edge lies near the feet, which the ground-plane depth needs.

Scores: ``detectMultiScale`` returns the SVM margin ``w`` of each grouped
window (0 on the decision boundary). It is mapped to [0, 1] by the logistic
``score = 1 / (1 + exp(-w / score_temperature))``, monotone, so ``w = 0``
reads 0.5 and, with the default temperature 0.5, ``w = 1`` reads 0.88. It is
not a calibrated probability (no labelled data of the deployment was used).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]

#: Share of the detection window that is margin around the person, per side
#: (x, y): 16 px of the 64 x 128 window (Dalal and Triggs 2005, section 3).
WINDOW_MARGIN = (16.0 / 64.0, 16.0 / 128.0)


def as_boxes(values: npt.ArrayLike, field: str = "boxes_xyxy") -> FloatArray:
    """Return ``values`` as finite (N, 4) ``(x0, y0, x1, y1)`` float64 with x1 > x0, y1 > y0.

    A single box (4,) becomes (1, 4); an empty input becomes (0, 4).

    Raises:
        InvalidInput: naming ``field``, for a wrong shape, NaN/inf or an inverted box
            (the reason names the first bad index).
    """
    try:
        boxes = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, "must be numeric, shape (N, 4)") from exc
    if boxes.shape == (4,):
        boxes = boxes[None, :]
    elif boxes.size == 0:
        boxes = np.zeros((0, 4))
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise InvalidInput(field, f"expected shape (N, 4), got {boxes.shape}")
    finite = np.isfinite(boxes).all(axis=1)
    if not np.all(finite):
        raise InvalidInput(field, f"NaN/inf at index {int(np.flatnonzero(~finite)[0])}")
    inverted = (boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1])
    if np.any(inverted):
        raise InvalidInput(field, f"needs x1 > x0 and y1 > y0 at index "
                                  f"{int(np.flatnonzero(inverted)[0])}")
    return boxes


def as_image_u8(image: npt.ArrayLike, field: str, *, colour: bool) -> UInt8Array:
    """Check an image: uint8 (H, W, 3) BGR, or with ``colour=False`` also (H, W) / (H, W, 1).

    Raises:
        InvalidInput: naming ``field``, stating the dtype and shape it got.
    """
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise InvalidInput(field, f"must be uint8, got {arr.dtype}")
    if not colour and arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    ok_shape = (arr.ndim == 3 and arr.shape[2] == 3) or (not colour and arr.ndim == 2)
    if not ok_shape:
        want = "(H, W, 3) BGR" if colour else "(H, W) grey or (H, W, 3) BGR"
        raise InvalidInput(field, f"expected shape {want}, got {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise InvalidInput(field, f"must not be empty, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def box_iou(box: FloatArray, boxes: FloatArray) -> FloatArray:
    """IoU (M,) of one box (4,) against boxes (M, 4), all xyxy."""
    ix0 = np.maximum(box[0], boxes[:, 0])
    iy0 = np.maximum(box[1], boxes[:, 1])
    ix1 = np.minimum(box[2], boxes[:, 2])
    iy1 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(ix1 - ix0, 0.0, None) * np.clip(iy1 - iy0, 0.0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    result: FloatArray = inter / np.maximum(area + areas - inter, 1e-12)
    return result


def nms(boxes: FloatArray, scores: FloatArray, iou_threshold: float) -> npt.NDArray[np.intp]:
    """Greedy non-maximum suppression; indices kept, best score first.

    A box is dropped when its IoU with an already kept, higher-scoring box
    exceeds ``iou_threshold``. Ties in score keep the lower index.
    """
    order = np.argsort(-scores, kind="stable")
    keep: list[int] = []
    while order.size:
        best = int(order[0])
        keep.append(best)
        rest = order[1:]
        order = rest[box_iou(boxes[best], boxes[rest]) <= iou_threshold]
    return np.asarray(keep, dtype=np.intp)


@dataclass(frozen=True)
class HogConfig:
    """Parameters of :class:`HogPeopleDetector`.

    Attributes:
        win_stride: window step (x, y) px, multiples of the 8 px cell; (4, 4)
            finds more people at about 4x the cost of (8, 8).
        padding: padding (x, y) px added around the image before scanning; lets
            windows reach people cut by the border.
        scale: pyramid step (> 1); 1.05 is OpenCV's default, 1.2 is ~3x faster
            and misses people between pyramid levels.
        hit_threshold: SVM margin a window needs (0 = the trained boundary);
            raise it to trade recall for precision.
        group_threshold: OpenCV's rectangle grouping: a detection needs more than
            this many overlapping windows (2 = OpenCV's default; 0 disables it).
        max_width_px: detect on a copy downscaled (INTER_AREA) to at most this
            width and scale the boxes back; None detects at full resolution.
            Downscaling by ``k`` speeds up by about ``k^2`` but people must be
            ``96 / k`` px tall to be found.
        upscale: enlarge the image by this factor (>= 1) before detecting, for
            cameras whose people are under the ~96 px the detector needs (a high
            tripod over a plaza); the result is still capped at ``max_width_px``.
            Costs about ``upscale^2``.
        nms_iou: IoU above which the lower-scoring of two boxes is suppressed.
        min_score: drop detections scoring below this (after the logistic map).
        score_temperature: temperature (> 0) of the margin -> score logistic.
        trim_margin: shrink each window by the detector's built-in margin
            (:data:`WINDOW_MARGIN`) to a box around the person.
    """

    win_stride: tuple[int, int] = (8, 8)
    padding: tuple[int, int] = (8, 8)
    scale: float = 1.05
    hit_threshold: float = 0.0
    group_threshold: int = 2
    max_width_px: int | None = 640
    upscale: float = 1.0
    nms_iou: float = 0.5
    min_score: float = 0.0
    score_temperature: float = 0.5
    trim_margin: bool = True

    def __post_init__(self) -> None:
        for name in ("win_stride", "padding"):
            value = getattr(self, name)
            if len(value) != 2 or any(int(v) != v or v < 0 for v in value):
                raise InvalidInput(name, f"must be two whole numbers >= 0, got {value!r}")
        if any(v < 1 for v in self.win_stride):
            raise InvalidInput("win_stride", f"must be >= 1 px, got {self.win_stride!r}")
        if not (math.isfinite(self.scale) and self.scale > 1.0):
            raise InvalidInput("scale", f"must be > 1, got {self.scale!r}")
        if not math.isfinite(self.hit_threshold):
            raise InvalidInput("hit_threshold", "must be finite")
        if self.group_threshold < 0:
            raise InvalidInput("group_threshold", f"must be >= 0, got {self.group_threshold}")
        if self.max_width_px is not None and self.max_width_px < 64:
            raise InvalidInput("max_width_px", f"must be >= 64 (the window width) or None, "
                                               f"got {self.max_width_px}")
        if not (math.isfinite(self.upscale) and self.upscale >= 1.0):
            raise InvalidInput("upscale", f"must be >= 1, got {self.upscale!r}")
        if not 0.0 < self.nms_iou <= 1.0:
            raise InvalidInput("nms_iou", f"must be in (0, 1], got {self.nms_iou}")
        if not 0.0 <= self.min_score <= 1.0:
            raise InvalidInput("min_score", f"must be in [0, 1], got {self.min_score}")
        if not (math.isfinite(self.score_temperature) and self.score_temperature > 0.0):
            raise InvalidInput("score_temperature",
                               f"must be > 0, got {self.score_temperature}")


def margin_to_score(margin: npt.ArrayLike, temperature: float = 0.5) -> FloatArray:
    """SVM margins -> scores in [0, 1]: ``1 / (1 + exp(-margin / temperature))``."""
    w = np.asarray(margin, dtype=np.float64)
    result: FloatArray = 0.5 * (1.0 + np.tanh(w / (2.0 * temperature)))  # overflow-free logistic
    return result


class HogPeopleDetector:
    """OpenCV's default HOG people detector with downscaling, score map and NMS.

    Holds one OpenCV descriptor, built once (loading the SVM); :meth:`detect`
    keeps no state between calls.

    Args:
        config: detection parameters (see :class:`HogConfig`).
    """

    def __init__(self, config: HogConfig | None = None) -> None:
        self.config = config or HogConfig()
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(np.asarray(cv2.HOGDescriptor.getDefaultPeopleDetector(),
                                            dtype=np.float32))

    def detect(self, image: npt.ArrayLike, field: str = "image") -> tuple[FloatArray, FloatArray]:
        """Detect upright people.

        Args:
            image: uint8 (H, W, 3) BGR or (H, W) / (H, W, 1) grey.
            field: name used in errors, e.g. ``frames[2].images.left``.

        Returns:
            ``(boxes, scores)``: (N, 4) float64 xyxy pixels of the input image,
            clipped to it, and (N,) float64 scores in [0, 1], best first.

        Raises:
            InvalidInput: naming ``field``, for a wrong dtype or shape.
        """
        cfg = self.config
        img = as_image_u8(image, field, colour=False)
        height, width = img.shape[:2]
        factor = cfg.upscale
        if cfg.max_width_px is not None and width * factor > cfg.max_width_px:
            factor = cfg.max_width_px / width
        if factor != 1.0:
            size = (max(1, round(width * factor)), max(1, round(height * factor)))
            interp = cv2.INTER_AREA if factor < 1.0 else cv2.INTER_LINEAR
            img = np.asarray(cv2.resize(img, size, interpolation=interp), dtype=np.uint8)
        if img.shape[0] < 128 or img.shape[1] < 64:  # smaller than one detection window
            return np.zeros((0, 4)), np.zeros(0)
        found, weights = self._hog.detectMultiScale(
            img, hitThreshold=cfg.hit_threshold, winStride=tuple(cfg.win_stride),
            padding=tuple(cfg.padding), scale=cfg.scale, groupThreshold=cfg.group_threshold)
        rects = np.asarray(found, dtype=np.float64).reshape(-1, 4)
        if rects.shape[0] == 0:
            return np.zeros((0, 4)), np.zeros(0)
        scores = margin_to_score(np.asarray(weights, dtype=np.float64).reshape(-1),
                                 cfg.score_temperature)
        x, y, w, h = rects.T
        if cfg.trim_margin:
            mx, my = WINDOW_MARGIN
            x, y, w, h = x + mx * w, y + my * h, (1.0 - 2.0 * mx) * w, (1.0 - 2.0 * my) * h
        boxes = np.column_stack([x, y, x + w, y + h]) / factor
        boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0.0, width)
        boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0.0, height)
        good = (scores >= cfg.min_score) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        boxes, scores = boxes[good], scores[good]
        keep = nms(boxes, scores, cfg.nms_iou)
        return boxes[keep], scores[keep]
