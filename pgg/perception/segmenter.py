"""Box-prompted masks: the SAM adapter and its pure pre/postprocessing.

:class:`Segmenter` runs SAM's image encoder + prompt decoder (the official
segment-anything ONNX split) as :func:`sam_preprocess` + :func:`sam_box_prompt`
-> ``runner.run`` -> :func:`best_mask`; :func:`mask_centroid` gives a mask's
pixel centre.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from pgg.perception.runners import ModelError, Runner
from pgg.perception.transforms import _resize, as_boxes, as_rgb, normalize_chw

Array = npt.NDArray[Any]
Float32Array = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
UInt8Array = npt.NDArray[np.uint8]

SAM_MEAN = (123.675, 116.28, 103.53)  # on 0..255 values
SAM_STD = (58.395, 57.12, 57.375)


@dataclass(frozen=True)
class SegmenterConfig:
    """SAM prompting.

    Attributes:
        image_size: encoder input side, px (SAM: 1024).
        pad_point: append SAM's padding point ``(0, 0)`` label -1 to each box
            prompt. SAM's prompt encoder pads only point prompts without a box
            (``pad=(boxes is None)``), and the segment-anything ONNX notebook
            feeds a box as its two corners alone, so the default is False; set
            True for exports that need a fixed point count of 3.
    """

    image_size: int = 1024
    pad_point: bool = False


class SamFrame(NamedTuple):
    """The encoder input and the sizes needed to map prompts into it."""

    image: Float32Array
    """``[1, 3, S, S]`` float32, SAM-normalized, zero-padded bottom/right."""
    orig_hw: tuple[int, int]
    resized_hw: tuple[int, int]


def sam_preprocess(image_rgb: UInt8Array, size: int = 1024) -> SamFrame:
    """Resize the longest side to ``size`` (SAM's rounding), normalize, pad to ``size``^2."""
    h, w = image_rgb.shape[:2]
    scale = size / max(h, w)
    hw = (int(h * scale + 0.5), int(w * scale + 0.5))
    x = normalize_chw(_resize(image_rgb, hw), SAM_MEAN, SAM_STD)
    out = np.zeros((1, 3, size, size), dtype=np.float32)
    out[0, :, :hw[0], :hw[1]] = x
    return SamFrame(out, (h, w), hw)


def sam_box_prompt(boxes_xyxy: FloatArray, frame: SamFrame, pad_point: bool = False
                   ) -> tuple[Float32Array, Float32Array]:
    """Decoder ``point_coords (K, P, 2)`` and ``point_labels (K, P)`` for K boxes.

    Each box is its top-left (label 2) and bottom-right (label 3) corner,
    mapped into the resized frame per axis as SAM's ``apply_coords`` does; with
    ``pad_point`` a ``(0, 0)`` label -1 point follows (P = 3, else 2).
    """
    sy = frame.resized_hw[0] / frame.orig_hw[0]
    sx = frame.resized_hw[1] / frame.orig_hw[1]
    coords = boxes_xyxy.reshape(-1, 2, 2) * np.array([sx, sy])
    labels = np.tile(np.array([2.0, 3.0]), (len(boxes_xyxy), 1))
    if pad_point:
        coords = np.concatenate([coords, np.zeros((len(coords), 1, 2))], axis=1)
        labels = np.concatenate([labels, -np.ones((len(labels), 1))], axis=1)
    return coords.astype(np.float32), labels.astype(np.float32)


def best_mask(mask_logits: Array, iou_predictions: Array) -> BoolArray:
    """The mask ``(H, W)`` of the best predicted IoU among ``mask_logits (M, H, W)``; > 0 = in."""
    return np.asarray(mask_logits[int(np.argmax(iou_predictions))] > 0.0)


def mask_centroid(mask: npt.ArrayLike) -> tuple[float, float] | None:
    """Pixel ``(x, y)`` mean of a boolean ``(H, W)`` mask's pixels; None when empty."""
    ys, xs = np.nonzero(np.asarray(mask, dtype=bool))
    if xs.size == 0:
        return None
    return float(xs.mean()), float(ys.mean())


class Segmenter:
    """Box-prompted masks from a SAM encoder/decoder pair (one encoder run per image)."""

    def __init__(self, encoder: Runner, decoder: Runner,
                 config: SegmenterConfig | None = None) -> None:
        self.encoder = encoder
        self.decoder = decoder
        self.config = config or SegmenterConfig()

    @property
    def runners(self) -> list[Runner]:
        """Encoder, decoder."""
        return [self.encoder, self.decoder]

    def masks(self, image_rgb: npt.ArrayLike, boxes_xyxy: npt.ArrayLike) -> BoolArray:
        """One boolean ``(H, W)`` mask per box -> ``(K, H, W)``; no boxes -> ``(0, H, W)``.

        The decoder runs once per box (the official export takes one prompt set).

        Raises:
            InvalidInput: a bad image or box.
            ModelError: the decoder's masks are not the image's size.
        """
        image = as_rgb(image_rgb)
        boxes = as_boxes(boxes_xyxy)
        h, w = image.shape[:2]
        out = np.zeros((len(boxes), h, w), dtype=bool)
        if not len(boxes):
            return out
        frame = sam_preprocess(image, self.config.image_size)
        embedding = self.encoder.run({"image": frame.image})["image_embeddings"]
        coords, labels = sam_box_prompt(boxes, frame, self.config.pad_point)
        fixed = {"image_embeddings": embedding,
                 "mask_input": np.zeros((1, 1, 256, 256), dtype=np.float32),
                 "has_mask_input": np.zeros(1, dtype=np.float32),
                 "orig_im_size": np.array([h, w], dtype=np.float32)}
        for k in range(len(boxes)):
            res = self.decoder.run({**fixed, "point_coords": coords[k:k + 1],
                                    "point_labels": labels[k:k + 1]})
            masks = res["masks"]
            if masks.shape[-2:] != (h, w):
                raise ModelError(f"segmenter decoder returned masks {masks.shape}, expected "
                                 f"[1,M,{h},{w}] (orig_im_size)")
            out[k] = best_mask(masks[0], res["iou_predictions"][0])
        return out
