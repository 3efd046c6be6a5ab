"""Rigid transforms ``target_from_source``: ``p_target = R @ p_source + t``.

Names say the direction (``body_from_camera``, ``world_from_body``), so a
composition reads like a chain: ``world_from_body.compose(body_from_camera)``
is ``world_from_camera``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo._checks import FloatArray, as_points, first_bad
from pgg.geo.rotations import quat_to_matrix

if TYPE_CHECKING:
    from pgg.geo.camera import CameraModel
    from pgg.schemas import CameraInfo

_ORTHO_TOL = 1.0e-6

#: Usual optical-to-REP-103 mounting (DESIGN.md §5): camera z forward = body x,
#: camera x right = body -y, camera y down = body -z.
OPTICAL_TO_BODY_XYZW: tuple[float, float, float, float] = (0.5, -0.5, 0.5, -0.5)


def check_rotations(r: FloatArray, field: str) -> None:
    """Raise InvalidInput naming ``field`` unless every (..., 3, 3) matrix is a rotation."""
    if not np.all(np.isfinite(r)):
        raise InvalidInput(field, "must be finite, got NaN or inf")
    m = r.reshape(-1, 3, 3)
    err = np.abs(np.einsum("nki,nkj->nij", m, m) - np.eye(3)).reshape(-1, 9).max(axis=1)
    # det = row 0 . (row 1 x row 2), written out (LAPACK's batched det is slower)
    det = (m[:, 0, 0] * (m[:, 1, 1] * m[:, 2, 2] - m[:, 1, 2] * m[:, 2, 1])
           - m[:, 0, 1] * (m[:, 1, 0] * m[:, 2, 2] - m[:, 1, 2] * m[:, 2, 0])
           + m[:, 0, 2] * (m[:, 1, 0] * m[:, 2, 1] - m[:, 1, 1] * m[:, 2, 0]))
    bad = (err > _ORTHO_TOL) | (det < 0.0)
    if np.any(bad):
        raise InvalidInput(field, f"must be a proper rotation (orthonormal, det +1) at index "
                                  f"{first_bad(bad)}")


@dataclass(frozen=True)
class Rigid:
    """One rigid transform: rotation (3, 3) and translation (3,) metres."""

    rotation: FloatArray
    translation: FloatArray

    def __post_init__(self) -> None:
        r = np.array(self.rotation, dtype=np.float64)
        t = np.array(self.translation, dtype=np.float64).reshape(-1)
        if r.shape != (3, 3):
            raise InvalidInput("rotation", f"expected shape (3, 3), got {r.shape}")
        if t.shape != (3,):
            raise InvalidInput("translation", f"expected shape (3,), got {t.shape}")
        check_rotations(r[None], "rotation")
        if not np.all(np.isfinite(t)):
            raise InvalidInput("translation", "must be finite, got NaN or inf")
        r.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)

    @classmethod
    def identity(cls) -> Rigid:
        """The identity transform."""
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_quaternion(cls, translation_m: npt.ArrayLike,
                        rotation_xyzw: npt.ArrayLike = OPTICAL_TO_BODY_XYZW) -> Rigid:
        """From a translation (3,) metres and a quaternion (x, y, z, w) (normalized here)."""
        rot = quat_to_matrix(rotation_xyzw, "rotation_xyzw")[0]
        t = as_points(translation_m, "translation_m", 3)[0]
        return cls(rot, t)

    def compose(self, other: Rigid) -> Rigid:
        """``self ∘ other``: apply ``other`` first, then ``self``."""
        return Rigid(self.rotation @ other.rotation,
                     self.rotation @ other.translation + self.translation)

    def inverse(self) -> Rigid:
        """The inverse transform ``source_from_target``."""
        rt = self.rotation.T
        return Rigid(rt, -rt @ self.translation)

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        """Transform points (N, 3) metres."""
        pts = as_points(points, "points", 3)
        result: FloatArray = pts @ self.rotation.T + self.translation
        return result

    def rotate(self, vectors: npt.ArrayLike) -> FloatArray:
        """Rotate direction vectors (N, 3) (no translation)."""
        vec = as_points(vectors, "vectors", 3)
        result: FloatArray = vec @ self.rotation.T
        return result


@dataclass(frozen=True)
class RigidBatch:
    """N rigid transforms: rotations (N, 3, 3), translations (N, 3) metres."""

    rotations: FloatArray
    translations: FloatArray

    def __post_init__(self) -> None:
        r = np.array(self.rotations, dtype=np.float64)
        t = np.array(self.translations, dtype=np.float64)
        if r.ndim != 3 or r.shape[1:] != (3, 3):
            raise InvalidInput("rotations", f"expected shape (N, 3, 3), got {r.shape}")
        if t.shape != (r.shape[0], 3):
            raise InvalidInput("translations", f"expected shape ({r.shape[0]}, 3), got {t.shape}")
        check_rotations(r, "rotations")
        if not np.all(np.isfinite(t)):
            raise InvalidInput("translations", "must be finite, got NaN or inf")
        r.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "rotations", r)
        object.__setattr__(self, "translations", t)

    def __len__(self) -> int:
        return int(self.rotations.shape[0])

    def __getitem__(self, index: int) -> Rigid:
        return Rigid(self.rotations[index], self.translations[index])

    def compose(self, other: Rigid | RigidBatch) -> RigidBatch:
        """``self[i] ∘ other[i]`` (or ``∘ other`` for one shared Rigid)."""
        if isinstance(other, Rigid):
            return RigidBatch(self.rotations @ other.rotation,
                              self.rotations @ other.translation + self.translations)
        if len(other) != len(self):
            raise InvalidInput("other", f"expected {len(self)} transforms, got {len(other)}")
        return RigidBatch(self.rotations @ other.rotations,
                          np.einsum("nij,nj->ni", self.rotations, other.translations)
                          + self.translations)

    def inverse(self) -> RigidBatch:
        """The N inverse transforms."""
        rt = np.swapaxes(self.rotations, 1, 2)
        return RigidBatch(rt, -np.einsum("nij,nj->ni", rt, self.translations))

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        """Transform point i (N, 3) by transform i."""
        pts = as_points(points, "points", 3)
        if pts.shape[0] != len(self):
            raise InvalidInput("points", f"expected shape ({len(self)}, 3), got {pts.shape}")
        result: FloatArray = np.einsum("nij,nj->ni", self.rotations, pts) + self.translations
        return result

    def rotate(self, vectors: npt.ArrayLike) -> FloatArray:
        """Rotate direction vector i (N, 3) by rotation i."""
        vec = as_points(vectors, "vectors", 3)
        if vec.shape[0] != len(self):
            raise InvalidInput("vectors", f"expected shape ({len(self)}, 3), got {vec.shape}")
        result: FloatArray = np.einsum("nij,nj->ni", self.rotations, vec)
        return result


def camera_rig(camera: CameraInfo) -> tuple[CameraModel, Rigid]:
    """The camera model and its body mounting from a window's wire ``camera``.

    Built once per distinct camera (a robot sends the same one in every window) and
    shared: both are immutable.
    """
    mount = camera.body_from_camera
    return _camera_rig(camera.width_px, camera.height_px, camera.fx_px, camera.fy_px,
                       camera.cx_px, camera.cy_px, tuple(camera.distortion),
                       camera.stereo_baseline_m, tuple(mount.translation_m),
                       tuple(mount.rotation_xyzw))


@lru_cache(maxsize=256)
def _camera_rig(width_px: int, height_px: int, fx_px: float, fy_px: float, cx_px: float,
                cy_px: float, distortion: tuple[float, ...], baseline_m: float | None,
                translation_m: tuple[float, ...], rotation_xyzw: tuple[float, ...],
                ) -> tuple[CameraModel, Rigid]:
    from pgg.geo.camera import CameraModel

    model = CameraModel(width_px, height_px, fx_px, fy_px, cx_px, cy_px,
                        distortion,  # type: ignore[arg-type]  # CameraModel checks its length
                        baseline_m)
    return model, Rigid.from_quaternion(list(translation_m), list(rotation_xyzw))
