"""WGS84 geodetic <-> ECEF <-> local ENU (East-North-Up) transforms.

All functions are vectorized over N points and backed by PROJ pipelines
(pyproj), so the maths is PROJ's, not ours. Angles are degrees, lengths
metres. Heights are ellipsoidal (WGS84), as GNSS receivers report them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from pyproj import Transformer

from pgg.errors import InvalidInput
from pgg.geo.rotations import matrix_to_rpy

FloatArray = npt.NDArray[np.float64]

_GEODETIC_TO_ECEF = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


def _as_float(values: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.atleast_1d(np.asarray(values, dtype=np.float64))
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(name, "must be finite (got NaN or inf)")
    return arr


def check_geodetic(lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_m: npt.ArrayLike,
                   prefix: str = "") -> tuple[FloatArray, FloatArray, FloatArray]:
    """Validate and broadcast geodetic coordinates.

    Raises:
        InvalidInput: naming ``lat_deg``, ``lon_deg`` or ``alt_m`` when a value
            is not finite or out of range.
    """
    lat = _as_float(lat_deg, prefix + "lat_deg")
    lon = _as_float(lon_deg, prefix + "lon_deg")
    alt = _as_float(alt_m, prefix + "alt_m")
    if np.any(np.abs(lat) > 90.0):
        raise InvalidInput(prefix + "lat_deg", "must lie in [-90, 90] degrees")
    if np.any(np.abs(lon) > 180.0):
        raise InvalidInput(prefix + "lon_deg", "must lie in [-180, 180] degrees")
    if np.any(np.abs(alt) > 1.0e5):
        raise InvalidInput(prefix + "alt_m", "must lie within +-100 km of the ellipsoid")
    lat, lon, alt = np.broadcast_arrays(lat, lon, alt)
    return lat, lon, alt


def geodetic_to_ecef(lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike,
                     alt_m: npt.ArrayLike) -> FloatArray:
    """WGS84 latitude, longitude (deg) and ellipsoidal height (m) -> ECEF (N, 3) metres."""
    lat, lon, alt = check_geodetic(lat_deg, lon_deg, alt_m)
    x, y, z = _GEODETIC_TO_ECEF.transform(lon, lat, alt)
    return np.column_stack([x, y, z])


def ecef_to_geodetic(ecef_m: npt.ArrayLike) -> FloatArray:
    """ECEF (N, 3) metres -> (N, 3) columns latitude deg, longitude deg, height m."""
    xyz = np.atleast_2d(_as_float(ecef_m, "ecef_m"))
    if xyz.shape[-1] != 3:
        raise InvalidInput("ecef_m", f"expected shape (N, 3), got {xyz.shape}")
    lon, lat, alt = _GEODETIC_TO_ECEF.transform(xyz[:, 0], xyz[:, 1], xyz[:, 2],
                                                direction="INVERSE")
    return np.column_stack([lat, lon, alt])


def enu_rotation(lat0_deg: npt.ArrayLike, lon0_deg: npt.ArrayLike) -> FloatArray:
    """Rotation matrix R (3, 3) with enu = R @ (ecef - ecef_origin); for arrays of
    origins (N,), one per origin (N, 3, 3)."""
    lat, lon = np.radians(lat0_deg), np.radians(lon0_deg)
    sl, cl, sp, cp = np.sin(lon), np.cos(lon), np.sin(lat), np.cos(lat)
    rows = ((-sl, cl, np.zeros_like(sl)), (-sp * cl, -sp * sl, cp), (cp * cl, cp * sl, sp))
    out: FloatArray = np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)
    return out


def frame_change(from_origin: tuple[float, float, float],
                 to_origin: tuple[float, float, float]) -> tuple[FloatArray, FloatArray]:
    """``(M (3, 3), t (3,))`` with ``enu_to = M @ enu_from + t`` for every point: the
    rigid motion from the ENU frame at ``from_origin`` to the one at ``to_origin``
    (each ``(lat_deg, lon_deg, alt_m)``), as ECEF between the two frames' rotations.
    """
    c = geodetic_to_ecef(*zip(from_origin, to_origin, strict=True))
    r_from, r_to = enu_rotation(from_origin[0], from_origin[1]), enu_rotation(*to_origin[:2])
    m: FloatArray = r_to @ r_from.T
    t: FloatArray = r_to @ (c[0] - c[1])
    return m, t


@dataclass(frozen=True)
class EnuFrame:
    """A local East-North-Up tangent frame anchored at a WGS84 origin.

    Geodetic <-> ENU runs through one PROJ pipeline (``cart`` + ``topocentric``);
    ECEF <-> ENU is the exact rotation about the origin.
    """

    lat0_deg: float
    lon0_deg: float
    alt0_m: float = 0.0
    _pipeline: Transformer = field(init=False, repr=False, compare=False)
    _origin_ecef: FloatArray = field(init=False, repr=False, compare=False)
    _rotation: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_geodetic(self.lat0_deg, self.lon0_deg, self.alt0_m, prefix="origin.")
        pipeline = Transformer.from_pipeline(
            "+proj=pipeline "
            "+step +proj=unitconvert +xy_in=deg +xy_out=rad "
            "+step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={self.lat0_deg!r} "
            f"+lon_0={self.lon0_deg!r} +h_0={self.alt0_m!r}"
        )
        object.__setattr__(self, "_pipeline", pipeline)
        object.__setattr__(self, "_origin_ecef",
                           geodetic_to_ecef(self.lat0_deg, self.lon0_deg, self.alt0_m)[0])
        object.__setattr__(self, "_rotation", enu_rotation(self.lat0_deg, self.lon0_deg))

    @property
    def rotation(self) -> FloatArray:
        """R (3, 3) with enu = R @ (ecef - origin_ecef)."""
        return self._rotation.copy()

    @property
    def origin(self) -> tuple[float, float, float]:
        """``(lat0_deg, lon0_deg, alt0_m)``: what names the frame (equal frames, equal
        origins)."""
        return (float(self.lat0_deg), float(self.lon0_deg), float(self.alt0_m))

    @property
    def origin_ecef(self) -> FloatArray:
        """The origin in ECEF metres, shape (3,)."""
        return self._origin_ecef.copy()

    def from_geodetic(self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike,
                      alt_m: npt.ArrayLike = 0.0) -> FloatArray:
        """WGS84 (deg, deg, m) -> ENU (N, 3) metres in this frame."""
        lat, lon, alt = check_geodetic(lat_deg, lon_deg, alt_m)
        e, n, u = self._pipeline.transform(lon, lat, alt)
        return np.column_stack([e, n, u])

    def to_geodetic(self, enu_m: npt.ArrayLike) -> FloatArray:
        """ENU (N, 3) metres -> (N, 3) columns latitude deg, longitude deg, height m."""
        enu = np.atleast_2d(_as_float(enu_m, "enu_m"))
        if enu.shape[-1] != 3:
            raise InvalidInput("enu_m", f"expected shape (N, 3), got {enu.shape}")
        lon, lat, alt = self._pipeline.transform(enu[:, 0], enu[:, 1], enu[:, 2],
                                                 direction="INVERSE")
        return np.column_stack([lat, lon, alt])

    def from_ecef(self, ecef_m: npt.ArrayLike) -> FloatArray:
        """ECEF (N, 3) -> ENU (N, 3) metres."""
        xyz = np.atleast_2d(_as_float(ecef_m, "ecef_m"))
        if xyz.shape[-1] != 3:
            raise InvalidInput("ecef_m", f"expected shape (N, 3), got {xyz.shape}")
        result: FloatArray = (xyz - self._origin_ecef) @ self._rotation.T
        return result

    def to_ecef(self, enu_m: npt.ArrayLike) -> FloatArray:
        """ENU (N, 3) -> ECEF (N, 3) metres."""
        enu = np.atleast_2d(_as_float(enu_m, "enu_m"))
        if enu.shape[-1] != 3:
            raise InvalidInput("enu_m", f"expected shape (N, 3), got {enu.shape}")
        result: FloatArray = enu @ self._rotation + self._origin_ecef
        return result

    def from_local_axes(self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike) -> FloatArray:
        """Rotations (N, 3, 3) taking vectors in the ENU axes at each (lat, lon) into
        this frame's axes: ``R0 @ R(lat, lon)^T`` (R as in :func:`enu_rotation`).

        A robot's INS reports its attitude in the East-North-Up axes where it
        stands; they turn against this frame's by about 1.6e-4 rad per km from the
        origin (the tilt of the vertical, and the meridians' convergence), 0.5 m at
        50 m range for a robot 50 km from the centre of a large map. Column 2 is
        the local up in this frame's axes.
        """
        lat, lon, _ = check_geodetic(lat_deg, lon_deg, 0.0)
        local = enu_rotation(np.atleast_1d(lat), np.atleast_1d(lon))  # (N, 3, 3)
        result: FloatArray = self._rotation @ np.swapaxes(local, -1, -2)
        return result

    def local_rpy(self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike,
                  world_from_body: npt.ArrayLike) -> FloatArray:
        """(N, 3) roll, pitch, yaw (rad) in the local ENU axes at each (lat, lon), as
        an INS reports them, of attitudes ``world_from_body`` (N, 3, 3) in this
        frame's axes: the inverse of turning a pose's attitude by
        :meth:`from_local_axes`."""
        axes = self.from_local_axes(lat_deg, lon_deg)
        return matrix_to_rpy(np.swapaxes(axes, -1, -2) @ np.asarray(world_from_body,
                                                                     dtype=np.float64))

    def vector_from_ecef(self, cov_or_vec: FloatArray) -> FloatArray:
        """Rotate a covariance (..., 3, 3) from ECEF axes into ENU axes."""
        r = self._rotation
        result: FloatArray = r @ cov_or_vec @ r.T
        return result
