"""Inputs of the association filter as parallel arrays that check their own shapes.

:class:`Observations` are N projected detections (from :mod:`pgg.geo`), each tied
to a track; :class:`CandidateRows` are M (observation, OSM element) pairs (from
:meth:`pgg.osm.OsmMap.candidates`, keyed by OSM key). Both are plain numpy so the
filter can be tested and benchmarked without a map.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
_T = TypeVar("_T")


def _check(arr: object, field: str, shape: tuple[int, ...], dtype: type,
           finite: bool = True) -> None:
    if not isinstance(arr, np.ndarray):
        raise InvalidInput(field, f"expected a numpy array, got {type(arr).__name__}")
    if arr.shape != shape:
        raise InvalidInput(field, f"expected shape {shape}, got {arr.shape}")
    if arr.dtype != dtype:
        raise InvalidInput(field, f"expected dtype {np.dtype(dtype)}, got {arr.dtype}")
    if finite and dtype is np.float64 and not np.isfinite(arr).all():
        bad_rows = ~np.isfinite(arr).reshape(shape[0], -1).all(axis=1)
        raise InvalidInput(f"{field}[{int(np.flatnonzero(bad_rows)[0])}]",
                           "must be finite (no NaN or inf)")


def not_spd(cov: FloatArray) -> BoolArray:
    """(N,) which of ``cov`` (N, 2, 2) are not symmetric positive definite (bit-exactly
    symmetric; NaN counts as not): the covariances the association refuses."""
    with np.errstate(invalid="ignore", over="ignore"):
        det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] * cov[:, 1, 0]
        bad: BoolArray = ~(cov[:, 0, 0] > 0) | ~(det > 0) | (cov[:, 0, 1] != cov[:, 1, 0])
    return bad


def _checked_already(cls: type[_T], **values: Any) -> _T:
    """A ``cls`` (a frozen dataclass of this module) from field values that cannot fail
    its ``__post_init__`` checks because they are rows of an instance that passed
    them, built without running them again (missing fields take their defaults).

    The association derives several of these per window from arrays of thousands
    of rows (a subsample, the depth hypotheses' candidates); the checks' finite and
    positive-definite scans of them were a sizeable part of its cost.
    """
    obj = object.__new__(cls)
    for f in fields(cls):  # type: ignore[arg-type]
        object.__setattr__(obj, f.name, values.get(f.name, f.default))
    return obj


@dataclass(frozen=True)
class Observations:
    """N observations of tracked objects in the local ENU frame.

    Attributes:
        track_index: int64 (N,) index of each observation's track in the belief
            batch being updated (0..T-1).
        t_s: float64 (N,) observation times (s).
        point_enu: float64 (N, 2) projected world point, east/north metres.
        cov_enu: float64 (N, 2, 2) horizontal covariance of the point (m^2), or None
            (then ``sigma_m^2 I`` is used).
        camera_enu: float64 (N, 2) camera position (m), or None (no visibility test).
        az_min_rad, az_max_rad: float64 (N,) bearing interval of the detection
            from the camera, CCW from East (the interval runs CCW from min to max), or
            None.
        height_m: float64 (N,) height (m) of the projected point above the local
            ground (the robot's ground level under the camera), or None.
        camera_height_m: float64 (N,) height (m) of the camera above that ground, or
            None; with ``height_m`` it gives the height of any point along the ray
            (``ground_height`` under ``depth_bleed``).
        height_is_foot: the heights are of a building box's bottom-centre pixel at
            the observed depth (``facade_foot``: on the ground, or above it where
            a nearer object hides the facade's foot), not of a ground point.
    """

    track_index: IntArray
    t_s: FloatArray
    point_enu: FloatArray
    cov_enu: FloatArray | None = None
    camera_enu: FloatArray | None = None
    az_min_rad: FloatArray | None = None
    az_max_rad: FloatArray | None = None
    height_m: FloatArray | None = None
    camera_height_m: FloatArray | None = None
    height_is_foot: bool = False

    def __post_init__(self) -> None:
        n = len(self.track_index) if isinstance(self.track_index, np.ndarray) else -1
        _check(self.track_index, "observations.track_index", (max(n, 0),), np.int64)
        if n and int(self.track_index.min()) < 0:
            raise InvalidInput("observations.track_index", "must be >= 0")
        _check(self.t_s, "observations.t_s", (n,), np.float64)
        _check(self.point_enu, "observations.point_enu", (n, 2), np.float64)
        if self.cov_enu is not None:
            _check(self.cov_enu, "observations.cov_enu", (n, 2, 2), np.float64)
            bad = not_spd(self.cov_enu)
            if bad.any():
                raise InvalidInput(f"observations.cov_enu[{int(np.flatnonzero(bad)[0])}]",
                                   "must be symmetric positive definite")
        if self.camera_enu is not None:
            _check(self.camera_enu, "observations.camera_enu", (n, 2), np.float64)
        if (self.az_min_rad is None) != (self.az_max_rad is None):
            raise InvalidInput("observations.az_min_rad", "give both bearing bounds or neither")
        if self.az_min_rad is not None and self.az_max_rad is not None:
            _check(self.az_min_rad, "observations.az_min_rad", (n,), np.float64)
            _check(self.az_max_rad, "observations.az_max_rad", (n,), np.float64)
        if (self.height_m is None) != (self.camera_height_m is None):
            raise InvalidInput("observations.height_m", "give both heights or neither")
        if self.height_m is not None and self.camera_height_m is not None:
            _check(self.height_m, "observations.height_m", (n,), np.float64)
            _check(self.camera_height_m, "observations.camera_height_m", (n,), np.float64)

    def __len__(self) -> int:
        return len(self.track_index)

    def subset(self, index: IntArray) -> Observations:
        """The observations at ``index`` (int64, in that order).

        Rows of checked observations pass every check, so none runs again.
        """
        def pick(a: FloatArray | None) -> FloatArray | None:
            return None if a is None else a[index]

        return _checked_already(
            Observations, track_index=self.track_index[index], t_s=self.t_s[index],
            point_enu=self.point_enu[index], cov_enu=pick(self.cov_enu),
            camera_enu=pick(self.camera_enu), az_min_rad=pick(self.az_min_rad),
            az_max_rad=pick(self.az_max_rad), height_m=pick(self.height_m),
            camera_height_m=pick(self.camera_height_m), height_is_foot=self.height_is_foot)

    @classmethod
    def build(cls, track_index: npt.ArrayLike, t_s: npt.ArrayLike, point_enu: npt.ArrayLike,
              cov_enu: npt.ArrayLike | None = None, camera_enu: npt.ArrayLike | None = None,
              az_min_rad: npt.ArrayLike | None = None,
              az_max_rad: npt.ArrayLike | None = None,
              height_m: npt.ArrayLike | None = None,
              camera_height_m: npt.ArrayLike | None = None,
              height_is_foot: bool = False) -> Observations:
        """Convert array-likes to the right dtypes and build (shapes are still checked)."""
        def f(a: npt.ArrayLike | None) -> FloatArray | None:
            return None if a is None else np.asarray(a, dtype=np.float64)

        return cls(np.asarray(track_index, dtype=np.int64).reshape(-1),
                   np.asarray(t_s, dtype=np.float64).reshape(-1),
                   np.asarray(point_enu, dtype=np.float64).reshape(-1, 2),
                   f(cov_enu), f(camera_enu), f(az_min_rad), f(az_max_rad), f(height_m),
                   f(camera_height_m), height_is_foot)


@dataclass(frozen=True)
class CandidateRows:
    """M (observation, candidate OSM element) pairs.

    Attributes:
        obs_index: int64 (M,) row of :class:`Observations` each pair belongs to.
        key: int64 (M,) OSM key of the candidate.
        distance_m: float64 (M,) distance from the point to the geometry (m): 0
            inside a polygon, else to its boundary; to the centre line for a way.
        offset_enu: float64 (M, 2) nearest point on the geometry minus the point (m),
            or None (``mahalanobis`` then uses ``distance_m^2`` over the mean variance of S).
        half_width_m: float64 (M,) half the way's width (m) for ``path_areas``, or None.
        occluded: bool (M,) another footprint hides the candidate from the camera,
            or None.
        bearing_miss: bool (M,) the candidate's angular extent misses the
            detection's bearing interval, or None.
        depth_sample: int64 (M,) which depth hypothesis of the observation the row's
            distance was measured from under ``depth_bleed``: 0 the observed point,
            ``k >= 1`` the point moved along the camera ray to bleed slice ``k``
            (:func:`pgg.grounding.likelihood.bleed_samples`); None: all 0.
        wedge_coverage: float64 (M,) fraction in [0, 1] of the detection's bearing
            interval that the candidate way spans (``path_wedge``), or None.
        leaked: bool (M,) the row's distance (and coverage) were measured to a way
            touching the candidate, whose ground the candidate's mask leaked onto
            (``mask_leak``), or None.
        log_extent: float64 (M,) >= 0: log of the ratio of the visible ground of the
            candidate's surface within the detection's reach to that of a reference
            way crossing it (``surface_extent``,
            :func:`pgg.grounding.feature_geometry.extent_ratios`), or None.
        hypotheses: the ``(K + 1) N`` depth hypotheses of the N observations that
            ``depth_sample`` numbers (row ``k N + o``), where the rows were measured
            from them (:meth:`of_observations`), so that scoring the rows does not
            compute them again; None: the scoring computes them where it needs them.
    """

    obs_index: IntArray
    key: IntArray
    distance_m: FloatArray
    offset_enu: FloatArray | None = None
    half_width_m: FloatArray | None = None
    occluded: BoolArray | None = None
    bearing_miss: BoolArray | None = None
    depth_sample: IntArray | None = None
    wedge_coverage: FloatArray | None = None
    leaked: BoolArray | None = None
    log_extent: FloatArray | None = None
    hypotheses: Observations | None = None

    def __post_init__(self) -> None:
        m = len(self.obs_index) if isinstance(self.obs_index, np.ndarray) else -1
        _check(self.obs_index, "candidates.obs_index", (max(m, 0),), np.int64)
        _check(self.key, "candidates.key", (m,), np.int64)
        _check(self.distance_m, "candidates.distance_m", (m,), np.float64)
        if m and float(self.distance_m.min()) < 0.0:
            raise InvalidInput("candidates.distance_m", "must be >= 0")
        if self.offset_enu is not None:
            _check(self.offset_enu, "candidates.offset_enu", (m, 2), np.float64)
        if self.half_width_m is not None:
            _check(self.half_width_m, "candidates.half_width_m", (m,), np.float64)
            if m and float(self.half_width_m.min()) < 0.0:
                raise InvalidInput("candidates.half_width_m", "must be >= 0")
        for name in ("occluded", "bearing_miss", "leaked"):
            value = getattr(self, name)
            if value is not None:
                _check(value, f"candidates.{name}", (m,), np.bool_)
        if self.depth_sample is not None:
            _check(self.depth_sample, "candidates.depth_sample", (m,), np.int64)
            if m and int(self.depth_sample.min()) < 0:
                raise InvalidInput("candidates.depth_sample", "must be >= 0")
        if self.wedge_coverage is not None:
            _check(self.wedge_coverage, "candidates.wedge_coverage", (m,), np.float64)
            if m and not (float(self.wedge_coverage.min()) >= 0.0
                          and float(self.wedge_coverage.max()) <= 1.0):
                raise InvalidInput("candidates.wedge_coverage", "must lie in [0, 1]")
        if self.log_extent is not None:
            _check(self.log_extent, "candidates.log_extent", (m,), np.float64)
            if m and not float(self.log_extent.min()) >= 0.0:
                raise InvalidInput("candidates.log_extent", "must be >= 0")

    def __len__(self) -> int:
        return len(self.obs_index)

    def of_observations(self, hypotheses: Observations, n: int) -> CandidateRows:
        """These rows, of ``hypotheses``, the ``(K + 1) n`` depth hypotheses of ``n`` > 0
        observations (:func:`pgg.grounding.likelihood.bleed_observations`: row
        ``k n + o`` is observation o under hypothesis k), as rows of the observations,
        each with its hypothesis as ``depth_sample``; they keep ``hypotheses``.

        The fields kept passed the checks, and indices ``% n`` and ``// n`` of checked
        ones cannot fail them, so none runs again.
        """
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(obs_index=self.obs_index % n, depth_sample=self.obs_index // n,
                      hypotheses=hypotheses)
        return _checked_already(CandidateRows, **values)

    @classmethod
    def empty(cls) -> CandidateRows:
        """No candidate at all."""
        return cls(np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0))

    @classmethod
    def build(cls, obs_index: npt.ArrayLike, key: npt.ArrayLike, distance_m: npt.ArrayLike,
              offset_enu: npt.ArrayLike | None = None,
              half_width_m: npt.ArrayLike | None = None,
              occluded: npt.ArrayLike | None = None,
              bearing_miss: npt.ArrayLike | None = None,
              depth_sample: npt.ArrayLike | None = None,
              wedge_coverage: npt.ArrayLike | None = None,
              leaked: npt.ArrayLike | None = None,
              log_extent: npt.ArrayLike | None = None) -> CandidateRows:
        """Convert array-likes to the right dtypes and build (shapes are still checked)."""
        def b(a: npt.ArrayLike | None) -> BoolArray | None:
            return None if a is None else np.asarray(a, dtype=np.bool_).reshape(-1)

        return cls(np.asarray(obs_index, dtype=np.int64).reshape(-1),
                   np.asarray(key, dtype=np.int64).reshape(-1),
                   np.asarray(distance_m, dtype=np.float64).reshape(-1),
                   None if offset_enu is None
                   else np.asarray(offset_enu, dtype=np.float64).reshape(-1, 2),
                   None if half_width_m is None
                   else np.asarray(half_width_m, dtype=np.float64).reshape(-1),
                   b(occluded), b(bearing_miss),
                   None if depth_sample is None
                   else np.asarray(depth_sample, dtype=np.int64).reshape(-1),
                   None if wedge_coverage is None
                   else np.asarray(wedge_coverage, dtype=np.float64).reshape(-1),
                   b(leaked),
                   None if log_extent is None
                   else np.asarray(log_extent, dtype=np.float64).reshape(-1))
