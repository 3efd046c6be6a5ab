"""Perception defaults that need no learned weights: SGBM stereo depth and depth maps."""

from pgg.perception.depth import (
    box_depth,
    decode_depth_png,
    depth_from_float32,
    depth_from_mm,
    depth_to_mm,
    disparity_to_depth,
    encode_depth_png,
    mask_depth,
)
from pgg.perception.stereo import (
    SGBM_MODES,
    Disparity,
    StereoConfig,
    StereoRectification,
    StereoRig,
    compute_disparity,
    lr_consistent,
    stereo_rectification,
)

__all__ = [
    "SGBM_MODES",
    "Disparity",
    "StereoConfig",
    "StereoRectification",
    "StereoRig",
    "box_depth",
    "compute_disparity",
    "decode_depth_png",
    "depth_from_float32",
    "depth_from_mm",
    "depth_to_mm",
    "disparity_to_depth",
    "encode_depth_png",
    "lr_consistent",
    "mask_depth",
    "stereo_rectification",
]
