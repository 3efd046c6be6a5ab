"""Learned stereo disparity: the stereo net adapter and its pure pre/postprocessing.

:class:`StereoNet` runs a disparity net (FoundationStereo, RAFT-Stereo, ...) on
a rectified RGB pair as :func:`stereo_preprocess` -> ``runner.run`` ->
:func:`stereo_postprocess`. The classical default without learned weights is
:mod:`pgg.perception.stereo` (OpenCV StereoSGBM).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.perception.contracts import _fixed, _spec
from pgg.perception.runners import ModelError, Runner
from pgg.perception.transforms import IMAGENET_MEAN, IMAGENET_STD, as_rgb, normalize_chw

Array = npt.NDArray[Any]
Float32Array = npt.NDArray[np.float32]
UInt8Array = npt.NDArray[np.uint8]

#: Input normalizations by name: (mean, std) on the 0..255 scale.
STEREO_NORMALIZATIONS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "raw": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
    "unit": ((0.0, 0.0, 0.0), (255.0, 255.0, 255.0)),
    "imagenet": (tuple(255.0 * m for m in IMAGENET_MEAN), tuple(255.0 * s for s in IMAGENET_STD)),
}


@dataclass(frozen=True)
class StereoNetConfig:
    """Stereo net input handling.

    Attributes:
        normalization: ``raw`` (0..255 floats: FoundationStereo, RAFT-Stereo
            normalize inside the net), ``unit`` (0..1) or ``imagenet``.
        multiple: H and W are padded (edge-replicated, bottom/right) up to a
            multiple of this (the net's total stride); ignored when the model
            has static H, W, which are then padded to exactly.
    """

    normalization: str = "raw"
    multiple: int = 32

    def __post_init__(self) -> None:
        """Reject unknown normalization names and a non-positive multiple."""
        if self.normalization not in STEREO_NORMALIZATIONS:
            raise InvalidInput("normalization", f"unknown {self.normalization!r}; valid: "
                               f"{', '.join(STEREO_NORMALIZATIONS)}")
        if self.multiple < 1:
            raise InvalidInput("multiple", f"must be >= 1, got {self.multiple}")


def stereo_preprocess(left_rgb: UInt8Array, right_rgb: UInt8Array, config: StereoNetConfig,
                      fixed_hw: tuple[int, int] | None = None
                      ) -> tuple[Float32Array, Float32Array]:
    """``left``, ``right`` float32 ``[1, 3, Hp, Wp]``: normalized, padded bottom/right.

    Raises:
        InvalidInput: the images differ in shape or exceed a static model size.
    """
    if left_rgb.shape != right_rgb.shape:
        raise InvalidInput("right_rgb", f"shape {right_rgb.shape} differs from left "
                                        f"{left_rgb.shape}")
    h, w = left_rgb.shape[:2]
    m = config.multiple
    hp, wp = fixed_hw or (math.ceil(h / m) * m, math.ceil(w / m) * m)
    if hp < h or wp < w:
        raise InvalidInput("left_rgb", f"{h}x{w} exceeds the model's static input {hp}x{wp}")
    mean, std = STEREO_NORMALIZATIONS[config.normalization]
    pad = ((0, 0), (0, hp - h), (0, wp - w))
    left = np.pad(normalize_chw(left_rgb, mean, std), pad, mode="edge")[None]
    right = np.pad(normalize_chw(right_rgb, mean, std), pad, mode="edge")[None]
    return left, right


def stereo_postprocess(disparity: Array, hw: tuple[int, int]) -> Float32Array:
    """float32 ``(H, W)`` disparity px from ``[1,1,Hp,Wp]``/``[1,Hp,Wp]``: padding cropped,
    values <= 0 or non-finite set to NaN."""
    if disparity.ndim not in (3, 4) or disparity.shape[-2] < hw[0] or disparity.shape[-1] < hw[1]:
        raise ModelError(f"stereo net returned disparity {disparity.shape}, expected "
                         f"[1,1,H,W] or [1,H,W] covering {hw[0]}x{hw[1]}")
    d = disparity.reshape(disparity.shape[-2:])[:hw[0], :hw[1]].astype(np.float32)
    d[~(np.isfinite(d) & (d > 0))] = np.nan
    return d


class StereoNet:
    """Disparity of a rectified RGB pair from a stereo runner."""

    def __init__(self, runner: Runner, config: StereoNetConfig | None = None) -> None:
        self.runner = runner
        self.config = config or StereoNetConfig()
        self._fixed_hw = _fixed(_spec(runner, "left"), (2, 3))

    @property
    def runners(self) -> list[Runner]:
        """The one network."""
        return [self.runner]

    def disparity(self, left_rgb: npt.ArrayLike, right_rgb: npt.ArrayLike) -> Float32Array:
        """float32 ``(H, W)`` left-image disparity px, NaN where invalid."""
        left, right = as_rgb(left_rgb, "left_rgb"), as_rgb(right_rgb, "right_rgb")
        lt, rt = stereo_preprocess(left, right, self.config, self._fixed_hw)
        out = self.runner.run({"left": lt, "right": rt})["disparity"]
        return stereo_postprocess(out, (left.shape[0], left.shape[1]))
