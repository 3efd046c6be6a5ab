"""Geographic bounding boxes ``(min_lon, min_lat, max_lon, max_lat)`` in WGS84 degrees.

A box whose ``min_lon`` exceeds its ``max_lon`` crosses the antimeridian (as in
RFC 7946, section 5.2): ``(179.9, -16.6, -179.9, -16.4)`` is 0.2 degrees wide
around longitude 180.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import shapely

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame

BBox = tuple[float, float, float, float]
FloatArray = npt.NDArray[np.float64]

#: widest box across the antimeridian (degrees of longitude); a wider "crossing" box
#: is taken for swapped longitudes and refused
MAX_CROSSING_SPAN_DEG = 180.0


def validate_bbox(bbox: Sequence[float | str]) -> BBox:
    """Check a ``(min_lon, min_lat, max_lon, max_lat)`` box and return it as floats.

    Raises:
        InvalidInput: field ``bbox`` when it has not four finite numbers, a
            min not below its max, or a value outside [-180, 180] / [-90, 90]. A
            ``min_lon`` above ``max_lon`` is a box across the antimeridian when it
            spans at most :data:`MAX_CROSSING_SPAN_DEG` (else, most likely swapped
            longitudes, an error).
    """
    try:
        values = tuple(float(v) for v in bbox)
    except (TypeError, ValueError):
        raise InvalidInput("bbox", f"expected four numbers, got {bbox!r}") from None
    if len(values) != 4:
        raise InvalidInput("bbox", f"expected (min_lon, min_lat, max_lon, max_lat), "
                           f"got {len(values)} values")
    min_lon, min_lat, max_lon, max_lat = values
    if not all(math.isfinite(v) for v in values):
        raise InvalidInput("bbox", "values must be finite")
    if not (-180.0 <= min_lon <= 180.0 and -180.0 <= max_lon <= 180.0):
        raise InvalidInput("bbox", "longitudes must lie in [-180, 180] degrees")
    if not (-90.0 <= min_lat <= 90.0 and -90.0 <= max_lat <= 90.0):
        raise InvalidInput("bbox", "latitudes must lie in [-90, 90] degrees")
    span = lon_span(min_lon, max_lon)
    if not (span > 0.0 and (min_lon < max_lon or span <= MAX_CROSSING_SPAN_DEG)
            and min_lat < max_lat):
        raise InvalidInput("bbox", "min_lon must be < max_lon and min_lat < max_lat "
                           f"(got {min_lon}, {min_lat}, {max_lon}, {max_lat}); a box across "
                           f"the antimeridian has min_lon > max_lon and spans at most "
                           f"{MAX_CROSSING_SPAN_DEG:g} degrees of longitude")
    return min_lon, min_lat, max_lon, max_lat


def wrap_lon(lon: npt.ArrayLike) -> FloatArray:
    """Longitudes (deg) wrapped into [-180, 180)."""
    out: FloatArray = (np.asarray(lon, dtype=np.float64) + 180.0) % 360.0 - 180.0
    return out


def lon_span(min_lon: float, max_lon: float) -> float:
    """Degrees east from ``min_lon`` to ``max_lon``, in [0, 360): across 180 when min > max."""
    return (max_lon - min_lon) % 360.0 if max_lon != min_lon + 360.0 else 360.0


def lon_centre(lon: npt.ArrayLike) -> float:
    """Centre (deg, in [-180, 180)) of the shortest arc of longitudes holding every ``lon``.

    The arc leaves out the widest gap between neighbouring longitudes around the
    circle, so points on both sides of the antimeridian (179.9 and -179.9) centre
    on 180, not on 0.
    """
    raw = np.ravel(np.asarray(lon, dtype=np.float64))
    if len(raw) == 0:
        raise ValueError("no longitudes")
    lo, hi = float(raw.min()), float(raw.max())
    if hi < 180.0 and hi - lo <= 180.0:
        return (lo + hi) / 2.0  # the arc from lo to hi is the shortest: its plain midpoint
    v = np.unique(wrap_lon(raw))  # sorted; +180 is -180
    gaps = np.diff(np.concatenate([v, v[:1] + 360.0]))  # gap after each value, east
    widest = int(np.argmax(gaps))
    if widest == len(v) - 1:  # the arc does not cross 180
        return (float(v[0]) + float(v[-1])) / 2.0
    start = v[widest + 1]  # the arc runs east from here ...
    span = 360.0 - float(gaps[widest])  # ... this far
    return float(wrap_lon(start + span / 2.0))


def parse_bbox(text: str) -> BBox:
    """Parse ``"MIN_LON,MIN_LAT,MAX_LON,MAX_LAT"`` (degrees) and validate it."""
    return validate_bbox([p.strip() for p in text.split(",")])


def bbox_centre(bbox: BBox) -> tuple[float, float]:
    """``(lat, lon)`` of the box centre, degrees (across the antimeridian too)."""
    lat = (bbox[1] + bbox[3]) / 2.0
    if bbox[0] <= bbox[2]:
        return lat, (bbox[0] + bbox[2]) / 2.0
    return lat, float(wrap_lon(bbox[0] + lon_span(bbox[0], bbox[2]) / 2.0))


def bbox_polygon_enu(frame: EnuFrame, bbox: BBox, samples: int = 16) -> shapely.Polygon:
    """The box as a polygon in ``frame``'s ENU metres, edges densified to ``samples`` points."""
    min_lon, min_lat, max_lon, max_lat = bbox
    t = np.linspace(0.0, 1.0, samples, endpoint=False)
    if min_lon <= max_lon:
        lon = np.concatenate([min_lon + t * (max_lon - min_lon), np.full(samples, max_lon),
                              max_lon - t * (max_lon - min_lon), np.full(samples, min_lon)])
    else:  # across the antimeridian: east from min_lon past 180, wrapped back
        span = lon_span(min_lon, max_lon)
        lon = wrap_lon(np.concatenate([min_lon + t * span, np.full(samples, min_lon + span),
                                       min_lon + span - t * span, np.full(samples, min_lon)]))
    lat = np.concatenate([np.full(samples, min_lat), min_lat + t * (max_lat - min_lat),
                          np.full(samples, max_lat), max_lat - t * (max_lat - min_lat)])
    enu = frame.from_geodetic(lat, lon, 0.0)
    return shapely.Polygon(enu[:, :2])
