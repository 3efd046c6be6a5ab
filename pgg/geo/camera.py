"""Pinhole camera with Brown-Conrady distortion (OpenCV convention).

Optical frame: x right, y down, z forward (metres). Pixel coordinates (u, v)
follow OpenCV: u right, v down, the centre of the top-left pixel at (0, 0).
"Normalized" coordinates are the undistorted ``(x / z, y / z)``.

Distortion coefficients ``(k1, k2, p1, p2, k3)``, as ``cv2.projectPoints``::

    r2 = x^2 + y^2,  radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
    u = fx xd + cx,  v = fy yd + cy
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo._checks import BoolArray, FloatArray, as_points, first_bad

_UNDISTORT_TOL = 1.0e-12  # normalized units; 1e-12 * f(~3000 px) is far below 1e-9 px
_UNDISTORT_MAX_ITER = 30


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of one (left, for stereo) camera.

    Attributes:
        width_px, height_px: image size in pixels (> 0).
        fx_px, fy_px: focal lengths in pixels (> 0).
        cx_px, cy_px: principal point in pixels.
        distortion: ``(k1, k2, p1, p2, k3)``, OpenCV Brown-Conrady.
        stereo_baseline_m: stereo baseline in metres (> 0), or None for a mono camera.

    Raises:
        InvalidInput: at construction, naming the offending field.
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    stereo_baseline_m: float | None = None

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InvalidInput(name, f"must be a number, got {type(value).__name__}")
            if not math.isfinite(value):
                raise InvalidInput(name, "must be finite")
        for name in ("width_px", "height_px", "fx_px", "fy_px"):
            if getattr(self, name) <= 0:
                raise InvalidInput(name, f"must be > 0, got {getattr(self, name)}")
        for name in ("width_px", "height_px"):
            if float(getattr(self, name)) != int(getattr(self, name)):
                raise InvalidInput(name, "must be a whole number of pixels")
        try:
            coeffs = tuple(float(c) for c in self.distortion)
        except (TypeError, ValueError) as exc:
            raise InvalidInput("distortion", "must be 5 numbers (k1, k2, p1, p2, k3)") from exc
        if len(coeffs) != 5:
            raise InvalidInput("distortion", f"expected 5 coefficients (k1, k2, p1, p2, k3), "
                                             f"got {len(coeffs)}")
        if not all(math.isfinite(c) for c in coeffs):
            raise InvalidInput("distortion", "must be finite")
        object.__setattr__(self, "distortion", coeffs)
        b = self.stereo_baseline_m
        if b is not None and (not math.isfinite(b) or b <= 0.0):
            raise InvalidInput("stereo_baseline_m", f"must be > 0 metres or null, got {b}")

    @property
    def matrix(self) -> FloatArray:
        """The intrinsic matrix K (3, 3)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px],
                         [0.0, 0.0, 1.0]])

    def distort(self, normalized: npt.ArrayLike) -> FloatArray:
        """Undistorted normalized coords (N, 2) -> distorted normalized coords (N, 2)."""
        xy = as_points(normalized, "normalized", 2)
        return self._distort(xy)

    def _distort(self, xy: FloatArray) -> FloatArray:
        k1, k2, p1, p2, k3 = self.distortion
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.column_stack([xd, yd])

    def distortion_jacobian(self, normalized: FloatArray) -> FloatArray:
        """d(distorted)/d(undistorted) (N, 2, 2) at undistorted normalized coords (N, 2)."""
        k1, k2, p1, p2, k3 = self.distortion
        x, y = normalized[:, 0], normalized[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        g = 2.0 * k1 + 4.0 * k2 * r2 + 6.0 * k3 * r2 * r2  # d(radial)/dx = g x
        jac = np.empty((normalized.shape[0], 2, 2))
        jac[:, 0, 0] = radial + g * x * x + 2.0 * p1 * y + 6.0 * p2 * x
        jac[:, 0, 1] = g * x * y + 2.0 * p1 * x + 2.0 * p2 * y
        jac[:, 1, 0] = g * x * y + 2.0 * p1 * x + 2.0 * p2 * y
        jac[:, 1, 1] = radial + g * y * y + 6.0 * p1 * y + 2.0 * p2 * x
        return jac

    def project(self, points_cam: npt.ArrayLike) -> FloatArray:
        """Points in the optical frame (N, 3) metres, z > 0 -> pixels (N, 2), with distortion.

        Raises:
            InvalidInput: ``points_cam`` with a point at or behind the camera (z <= 0).
        """
        pts = as_points(points_cam, "points_cam", 3)
        behind = pts[:, 2] <= 0.0
        if np.any(behind):
            raise InvalidInput("points_cam", f"z must be > 0 (in front of the camera) at index "
                                             f"{first_bad(behind)}")
        xd = self._distort(pts[:, :2] / pts[:, 2:3])
        return np.column_stack([self.fx_px * xd[:, 0] + self.cx_px,
                                self.fy_px * xd[:, 1] + self.cy_px])

    def undistort(self, pixels: npt.ArrayLike) -> FloatArray:
        """Pixels (N, 2) -> undistorted normalized coords (N, 2) (x / z, y / z).

        Newton iterations on the 2x2 distortion Jacobian, vectorized over N;
        converges to below 1e-12 (normalized) for realistic lenses.

        Raises:
            InvalidInput: ``pixels`` NaN/inf, or a pixel outside the region where
                the distortion model can be inverted (no root, or only a root where the
                model folds back or through the centre: beyond the lens's field of view).
        """
        xy, bad = self._undistort(as_points(pixels, "pixels", 2))
        if np.any(bad):
            raise InvalidInput("pixels", f"cannot undistort pixel at index {first_bad(bad)}: "
                                         "outside the distortion model's invertible range")
        return xy

    def invertible(self, pixels: npt.ArrayLike) -> BoolArray:
        """Which pixels (N, 2) :meth:`undistort` can invert (N,) (all, without distortion).

        Raises:
            InvalidInput: ``pixels`` NaN/inf.
        """
        return ~self._undistort(as_points(pixels, "pixels", 2))[1]

    def _undistort(self, uv: FloatArray) -> tuple[FloatArray, BoolArray]:
        """:meth:`undistort`'s coordinates (N, 2) and which pixels failed to invert (N,)."""
        target = np.column_stack([(uv[:, 0] - self.cx_px) / self.fx_px,
                                  (uv[:, 1] - self.cy_px) / self.fy_px])
        if not any(self.distortion) or not len(target):
            return target, np.zeros(len(target), dtype=bool)
        xy = target.copy()
        # Far outside the lens's valid range Newton may diverge; such points end
        # non-finite or with a large residual and are reported as failed.
        with np.errstate(all="ignore"):
            for _ in range(_UNDISTORT_MAX_ITER):
                residual = self._distort(xy) - target
                if np.max(np.abs(residual)) < _UNDISTORT_TOL:
                    break
                jac = self.distortion_jacobian(xy)
                det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
                step_x = (jac[:, 1, 1] * residual[:, 0] - jac[:, 0, 1] * residual[:, 1]) / det
                step_y = (jac[:, 0, 0] * residual[:, 1] - jac[:, 1, 0] * residual[:, 0]) / det
                xy = xy - np.column_stack([step_x, step_y])
            err = np.abs(self._distort(xy) - target).max(axis=1)
            # A root where the distortion map folds back (its Jacobian's determinant
            # not positive) or through the centre (the ray on the pixel's far side)
            # solves the polynomial but is not where the ray came from.
            jac = self.distortion_jacobian(xy)
            det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
            same_side = np.einsum("ij,ij->i", xy, target) >= 0.0
        bad: BoolArray = ~((err < 1.0e-9) & (det > 0.0) & same_side)
        return xy, bad

    def ray(self, pixels: npt.ArrayLike) -> FloatArray:
        """Pixels (N, 2) -> unit viewing rays (N, 3) in the optical frame (z > 0)."""
        xy = self.undistort(pixels)
        rays = np.column_stack([xy, np.ones(xy.shape[0])])
        result: FloatArray = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        return result

    def contains(self, pixels: npt.ArrayLike) -> BoolArray:
        """Whether pixels (N, 2) lie on the image, ``0 <= u <= width``, ``0 <= v <= height``."""
        uv = as_points(pixels, "pixels", 2)
        result: BoolArray = ((uv[:, 0] >= 0.0) & (uv[:, 0] <= self.width_px)
                             & (uv[:, 1] >= 0.0) & (uv[:, 1] <= self.height_px))
        return result
