"""Geographic bounding boxes ``(min_lon, min_lat, max_lon, max_lat)`` in WGS84 degrees."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import shapely

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame

BBox = tuple[float, float, float, float]


def validate_bbox(bbox: Sequence[float | str]) -> BBox:
    """Check a ``(min_lon, min_lat, max_lon, max_lat)`` box and return it as floats.

    Raises:
        InvalidInput: field ``bbox`` when it has not four finite numbers, a
            min not below its max, or a value outside [-180, 180] / [-90, 90].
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
    if not (min_lon < max_lon and min_lat < max_lat):
        raise InvalidInput("bbox", "min_lon must be < max_lon and min_lat < max_lat "
                           f"(got {min_lon}, {min_lat}, {max_lon}, {max_lat})")
    return min_lon, min_lat, max_lon, max_lat


def parse_bbox(text: str) -> BBox:
    """Parse ``"MIN_LON,MIN_LAT,MAX_LON,MAX_LAT"`` (degrees) and validate it."""
    return validate_bbox([p.strip() for p in text.split(",")])


def bbox_centre(bbox: BBox) -> tuple[float, float]:
    """``(lat, lon)`` of the box centre, degrees."""
    return (bbox[1] + bbox[3]) / 2.0, (bbox[0] + bbox[2]) / 2.0


def bbox_polygon_enu(frame: EnuFrame, bbox: BBox, samples: int = 16) -> shapely.Polygon:
    """The box as a polygon in ``frame``'s ENU metres, edges densified to ``samples`` points."""
    min_lon, min_lat, max_lon, max_lat = bbox
    t = np.linspace(0.0, 1.0, samples, endpoint=False)
    lon = np.concatenate([min_lon + t * (max_lon - min_lon), np.full(samples, max_lon),
                          max_lon - t * (max_lon - min_lon), np.full(samples, min_lon)])
    lat = np.concatenate([np.full(samples, min_lat), min_lat + t * (max_lat - min_lat),
                          np.full(samples, max_lat), max_lat - t * (max_lat - min_lat)])
    enu = frame.from_geodetic(lat, lon, 0.0)
    return shapely.Polygon(enu[:, :2])
