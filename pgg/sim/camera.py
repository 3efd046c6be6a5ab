"""The true camera of a window's frames and its image plane.

Frames: ENU world (metres, z up from the ground plane), REP-103 body, optical
camera (x right, y down, z forward); pixels (u right, v down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.sim.config import ScenarioConfig

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class CameraTrack:
    """The true camera of each frame of a window.

    Attributes:
        centre: (F, 3) optical centre, ENU metres.
        world_from_camera: (F, 3, 3) optical -> ENU rotation.
        axis_az: (F,) azimuth of the optical axis, rad CCW from East.
        way: int64 (F,) path feature index under the robot.
    """

    centre: FloatArray
    world_from_camera: FloatArray
    axis_az: FloatArray
    way: IntArray

    @classmethod
    def from_body(cls, cfg: ScenarioConfig, xy: FloatArray, yaw: FloatArray,
                  way: IntArray) -> CameraTrack:
        """From body positions (F, 2) ENU metres on the ground and yaws (F,) rad."""
        c, s = np.cos(yaw), np.sin(yaw)
        r_wb = np.zeros((len(yaw), 3, 3))
        r_wb[:, 0, 0], r_wb[:, 0, 1], r_wb[:, 1, 0], r_wb[:, 1, 1] = c, -s, s, c
        r_wb[:, 2, 2] = 1.0
        r_wc = r_wb @ cfg.body_from_camera_rotation
        centre = np.column_stack([xy, np.zeros(len(yaw))]) + r_wb @ np.asarray(
            cfg.camera_translation_m)
        axis = r_wc[:, :, 2]
        return cls(centre=centre, world_from_camera=r_wc,
                   axis_az=np.arctan2(axis[:, 1], axis[:, 0]), way=way)

    def optical(self, points: FloatArray, frame: IntArray) -> FloatArray:
        """ENU points (M, 3) seen from the camera of ``frame`` (M,) -> optical (M, 3)."""
        rel = points - self.centre[frame]
        result: FloatArray = np.einsum("mji,mj->mi", self.world_from_camera[frame], rel)
        return result


def pixels(cfg: ScenarioConfig, p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Pixels ``(u, v)`` of optical-frame points ``p`` (..., 3), metres (undistorted
    pinhole; z floored at 1e-6 m)."""
    f = cfg.focal_px
    z = np.maximum(p[..., 2], 1e-6)
    return cfg.width_px / 2.0 + f * p[..., 0] / z, cfg.height_px / 2.0 + f * p[..., 1] / z


def clip_boxes(cfg: ScenarioConfig, box: FloatArray) -> FloatArray:
    """Boxes (M, 4) x0, y0, x1, y1 (pixels) clipped to the image."""
    out = box.copy()
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, float(cfg.width_px))
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, float(cfg.height_px))
    return out
