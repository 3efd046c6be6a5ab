"""Time-sorted GNSS/INS pose samples and their interpolation.

Attitude is ``world_from_body`` with world = ENU at each sample's own position
and body = REP-103 (see :mod:`pgg.geo.rotations`). Interpolated poses are
expressed in one :class:`~pgg.geo.frames.EnuFrame`: positions and attitudes, the
latter turned from the ENU axes at the interpolated position into the frame's
(:meth:`~pgg.geo.frames.EnuFrame.from_local_axes`; about 1.6e-4 rad per km from
the frame's origin).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo._checks import FloatArray, as_vector, check_nonnegative, first_bad
from pgg.geo.frames import EnuFrame
from pgg.geo.rotations import (
    matrix_to_quat,
    normalize_quaternions,
    quat_to_matrix,
    rpy_to_matrix,
    slerp,
)

#: Queries up to this far outside the sample span are clamped to the nearest
#: sample (GNSS/INS and camera clocks are rarely aligned to better than this).
DEFAULT_TIME_TOLERANCE_S = 0.05


@dataclass(frozen=True)
class PoseSamples:
    """Poses at N query times, in one ENU frame.

    Attributes:
        position_enu: (N, 3) metres, body origin.
        world_from_body_rot: (N, 3, 3) ENU-from-body rotations.
        quat_xyzw: (N, 4) the same rotations as quaternions.
        sigma_pos_m: (N,) 1-sigma position, metres, per axis.
        sigma_yaw_rad: (N,) 1-sigma yaw, radians.
    """

    position_enu: FloatArray
    world_from_body_rot: FloatArray
    quat_xyzw: FloatArray
    sigma_pos_m: FloatArray
    sigma_yaw_rad: FloatArray


@dataclass(frozen=True)
class PoseTrack:
    """T pose samples sorted by strictly increasing time.

    Build with :meth:`from_rpy` or :meth:`from_quaternions`; both validate and
    raise :class:`~pgg.errors.InvalidInput` naming ``<prefix><field>`` (e.g.
    ``pose.lat_deg``) and the first bad index.

    Attributes:
        t_s: (T,) seconds, strictly increasing.
        lat_deg, lon_deg: (T,) WGS84 degrees.
        alt_m: (T,) ellipsoidal height, metres.
        quat_xyzw: (T, 4) unit world_from_body quaternions (x, y, z, w).
        sigma_pos_m: (T,) >= 0 metres.
        sigma_yaw_rad: (T,) >= 0 radians.
    """

    t_s: FloatArray
    lat_deg: FloatArray
    lon_deg: FloatArray
    alt_m: FloatArray
    quat_xyzw: FloatArray
    sigma_pos_m: FloatArray
    sigma_yaw_rad: FloatArray

    @classmethod
    def from_quaternions(cls, t_s: npt.ArrayLike, lat_deg: npt.ArrayLike,
                         lon_deg: npt.ArrayLike, alt_m: npt.ArrayLike,
                         quat_xyzw: npt.ArrayLike, sigma_pos_m: npt.ArrayLike,
                         sigma_yaw_rad: npt.ArrayLike, *, prefix: str = "pose.") -> PoseTrack:
        """Validate samples with attitude as quaternions (T, 4) (x, y, z, w)."""
        t = as_vector(t_s, prefix + "t_s")
        n = t.shape[0]
        if n == 0:
            raise InvalidInput(prefix + "t_s", "need at least one pose sample")
        steps = np.diff(t)
        if np.any(steps <= 0.0):
            raise InvalidInput(prefix + "t_s", "must be strictly increasing; not at index "
                                               f"{first_bad(steps <= 0.0) + 1}")
        lat = as_vector(lat_deg, prefix + "lat_deg", n)
        lon = as_vector(lon_deg, prefix + "lon_deg", n)
        alt = as_vector(alt_m, prefix + "alt_m", n)
        for arr, name, limit in ((lat, "lat_deg", 90.0), (lon, "lon_deg", 180.0),
                                 (alt, "alt_m", 1.0e5)):
            out = np.abs(arr) > limit
            if np.any(out):
                raise InvalidInput(prefix + name, f"must lie in [-{limit:g}, {limit:g}] "
                                                  f"at index {first_bad(out)}")
        q = normalize_quaternions(quat_xyzw, prefix + "quat_xyzw")
        if q.shape[0] != n:
            raise InvalidInput(prefix + "quat_xyzw", f"expected shape ({n}, 4), got {q.shape}")
        sig_p = as_vector(sigma_pos_m, prefix + "sigma_pos_m", n)
        sig_y = as_vector(sigma_yaw_rad, prefix + "sigma_yaw_rad", n)
        check_nonnegative(sig_p, prefix + "sigma_pos_m")
        check_nonnegative(sig_y, prefix + "sigma_yaw_rad")
        return cls(t, lat, lon, alt, q, sig_p, sig_y)

    @classmethod
    def from_rpy(cls, t_s: npt.ArrayLike, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike,
                 alt_m: npt.ArrayLike, roll_rad: npt.ArrayLike, pitch_rad: npt.ArrayLike,
                 yaw_rad: npt.ArrayLike, sigma_pos_m: npt.ArrayLike,
                 sigma_yaw_rad: npt.ArrayLike, *, prefix: str = "pose.") -> PoseTrack:
        """Validate samples with attitude as roll, pitch, yaw (T,) radians."""
        n = np.atleast_1d(np.asarray(t_s)).shape[0]
        angles = [as_vector(a, prefix + name, n) for a, name in
                  ((roll_rad, "roll_rad"), (pitch_rad, "pitch_rad"), (yaw_rad, "yaw_rad"))]
        q = matrix_to_quat(rpy_to_matrix(*angles))
        return cls.from_quaternions(t_s, lat_deg, lon_deg, alt_m, q, sigma_pos_m,
                                    sigma_yaw_rad, prefix=prefix)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def interpolate(self, frame: EnuFrame, t_query_s: npt.ArrayLike,
                    tolerance_s: float = DEFAULT_TIME_TOLERANCE_S) -> PoseSamples:
        """Poses at query times (N,) seconds, in ``frame``.

        Position is linear in ENU, attitude slerp (in the local axes, then turned into
        the frame's), sigmas linear. Queries up to
        ``tolerance_s`` outside ``[t_s[0], t_s[-1]]`` take the end sample.

        Raises:
            InvalidInput: ``t_query_s`` NaN/inf or outside the span by more than
                ``tolerance_s``.
        """
        tq = as_vector(t_query_s, "t_query_s")
        t0, t1 = float(self.t_s[0]), float(self.t_s[-1])
        out = (tq < t0 - tolerance_s) | (tq > t1 + tolerance_s)
        if np.any(out):
            i = first_bad(out)
            raise InvalidInput("t_query_s", f"time {tq[i]!r} s at index {i} lies outside the "
                                            f"pose samples' span [{t0!r}, {t1!r}] s")
        tq = np.clip(tq, t0, t1)
        enu = frame.from_geodetic(self.lat_deg, self.lon_deg, self.alt_m)
        if len(self) == 1:
            idx = np.zeros(tq.shape[0], dtype=np.intp)
            frac = np.zeros(tq.shape[0])
            nxt = idx
        else:
            idx = np.clip(np.searchsorted(self.t_s, tq, side="right") - 1, 0, len(self) - 2)
            nxt = idx + 1
            frac = (tq - self.t_s[idx]) / (self.t_s[nxt] - self.t_s[idx])
        f = frac[:, None]
        pos = enu[idx] * (1.0 - f) + enu[nxt] * f
        q_local = slerp(self.quat_xyzw[idx], self.quat_xyzw[nxt], frac)
        geo = frame.to_geodetic(pos)
        rot = frame.from_local_axes(geo[:, 0], geo[:, 1]) @ quat_to_matrix(q_local)
        sig_p = self.sigma_pos_m[idx] * (1.0 - frac) + self.sigma_pos_m[nxt] * frac
        sig_y = self.sigma_yaw_rad[idx] * (1.0 - frac) + self.sigma_yaw_rad[nxt] * frac
        return PoseSamples(pos, rot, matrix_to_quat(rot), sig_p, sig_y)
