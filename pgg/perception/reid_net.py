"""Learned re-ID: the OSNet appearance-embedding adapter and its pure pre/postprocessing.

:class:`ReidNet` runs an OSNet-style runner as :func:`reid_crops` ->
``runner.run`` -> :func:`l2_normalize`. The fallback without learned weights is
:mod:`pgg.perception.reid` (striped colour histograms).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.perception.contracts import _fixed, _spec
from pgg.perception.runners import ModelError, Runner
from pgg.perception.transforms import IMAGENET_MEAN, IMAGENET_STD, _resize, as_boxes, as_rgb

Array = npt.NDArray[Any]
Float32Array = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class ReidConfig:
    """Re-ID batching: ``max_batch`` crops per run (a static batch dim overrides it)."""

    max_batch: int = 32


def reid_crops(image_rgb: UInt8Array, boxes_xyxy: FloatArray, hw: tuple[int, int] = (256, 128)
               ) -> Float32Array:
    """``(N, 3, h, w)`` float32 ImageNet-normalized crops of ``boxes_xyxy`` (outward-rounded).

    Raises:
        InvalidInput: a box with no pixel inside the image.
    """
    h, w = image_rgb.shape[:2]
    lo = np.floor(boxes_xyxy[:, :2]).astype(int).clip(0, [w, h])
    hi = np.ceil(boxes_xyxy[:, 2:]).astype(int).clip(0, [w, h])
    empty = np.flatnonzero((hi <= lo).any(axis=1))
    if empty.size:
        raise InvalidInput(f"boxes_xyxy[{int(empty[0])}]", f"no pixel inside the {w}x{h} image")
    crops = np.stack([_resize(np.ascontiguousarray(image_rgb[y0:y1, x0:x1]), hw)
                      for (x0, y0), (x1, y1) in zip(lo, hi, strict=True)])
    mean = np.asarray([255.0 * m for m in IMAGENET_MEAN], np.float32)
    std = np.asarray([255.0 * s for s in IMAGENET_STD], np.float32)
    return np.ascontiguousarray(((crops.astype(np.float32) - mean) / std).transpose(0, 3, 1, 2))


def l2_normalize(features: Array) -> Float32Array:
    """Rows of ``features (N, D)`` scaled to unit L2 norm (zero rows stay zero), float32."""
    f = np.asarray(features, dtype=np.float32)
    return np.asarray(f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12),
                      dtype=np.float32)


class ReidNet:
    """L2-normalized appearance embeddings of image crops from an OSNet-style runner."""

    def __init__(self, runner: Runner, config: ReidConfig | None = None) -> None:
        self.runner = runner
        self.config = config or ReidConfig()
        spec = _spec(runner, "images")
        self.crop_hw = _fixed(spec, (2, 3)) or (256, 128)
        self._static_batch = spec.shape[0] if isinstance(spec.shape[0], int) else None
        outputs = {o.name: o for o in runner.outputs}
        if "features" not in outputs:
            raise ModelError(f"re-ID runner has no output 'features'; outputs: "
                             f"{', '.join(outputs)}")
        dim = outputs["features"].shape[-1]
        if not isinstance(dim, int):  # free in the graph: learn it from one zero crop
            probe = np.zeros((self._static_batch or 1, 3, *self.crop_hw), dtype=np.float32)
            dim = int(runner.run({"images": probe})["features"].shape[-1])
        self.dim = dim

    @property
    def runners(self) -> list[Runner]:
        """The one network."""
        return [self.runner]

    def embed(self, image_rgb: npt.ArrayLike, boxes_xyxy: npt.ArrayLike) -> Float32Array:
        """float32 ``(N, D)`` unit-norm embeddings of the boxes' crops; no boxes -> ``(0, D)``."""
        image = as_rgb(image_rgb)
        boxes = as_boxes(boxes_xyxy)
        if not len(boxes):
            return np.zeros((0, self.dim), dtype=np.float32)
        crops = reid_crops(image, boxes, self.crop_hw)
        step = self._static_batch or self.config.max_batch
        parts = []
        for i in range(0, len(crops), step):
            chunk = crops[i:i + step]
            n = len(chunk)
            if self._static_batch and n < step:  # a static batch is filled with zeros
                chunk = np.concatenate([chunk, np.zeros((step - n, *chunk.shape[1:]),
                                                        dtype=np.float32)])
            parts.append(self.runner.run({"images": chunk})["features"][:n])
        return l2_normalize(np.concatenate(parts))
