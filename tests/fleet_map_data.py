"""A hand-built fleet-map fixture: two one-building OSM files and a window that sees it.

Shared by the unit and integration tests of :mod:`pgg.state.maps`.
"""

from __future__ import annotations

import math
from pathlib import Path

from pgg.schemas import Window, parse_window

LAT0, LON0 = 47.14, 9.52
FX = 1000.0


def osm_file(name: str, way_id: int) -> bytes:
    """One 10 m square building centred 25 m east of (LAT0, LON0), and a footway."""
    m_lat = 111_132.0
    m_lon = 111_320.0 * math.cos(math.radians(LAT0))
    corners = [(20.0, -5.0), (30.0, -5.0), (30.0, 5.0), (20.0, 5.0)]
    nodes = "".join(
        f'<node id="{i + 1}" version="1" lat="{LAT0 + n / m_lat:.9f}" '
        f'lon="{LON0 + e / m_lon:.9f}"/>' for i, (e, n) in enumerate(corners))
    lat = LAT0 - 1.0 / m_lat  # the footway 1 m south of the robot, 100 m long
    nodes += "".join(f'<node id="{i}" version="1" lat="{lat:.9f}" lon="{LON0 + e / m_lon:.9f}"/>'
                     for i, e in ((11, -50.0), (12, 50.0)))
    refs = "".join(f'<nd ref="{i}"/>' for i in (1, 2, 3, 4, 1))
    return (f'<?xml version="1.0" encoding="UTF-8"?><osm version="0.6" generator="test">{nodes}'
            f'<way id="{way_id}" version="1">{refs}<tag k="building" v="yes"/>'
            f'<tag k="name" v="{name}"/></way>'
            '<way id="900" version="1"><nd ref="11"/><nd ref="12"/>'
            '<tag k="highway" v="footway"/></way></osm>').encode()


def building_window(seq: int) -> Window:
    half = FX * 5.0 / 20.0  # the facade at 20 m ahead spans +-5 m
    det = {"label": "building", "bbox_xyxy_px": [500.0 - half, 300.0, 500.0 + half, 500.0],
           "depth_m": 20.0, "track_id": f"b{seq}"}
    frames = [{"t_s": seq * 3.0 + i * 0.5,
               "pose": {"lat_deg": LAT0, "lon_deg": LON0, "alt_m": 0.0, "yaw_rad": 0.0,
                        "sigma_pos_m": 0.5, "sigma_yaw_rad": 0.01},
               "detections": [det]} for i in range(3)]
    return parse_window({
        "robot_id": "r", "recording_id": "rec", "window_id": f"rec/{seq}", "seq": seq,
        "t_start_s": seq * 3.0, "t_end_s": seq * 3.0 + 3.0,
        "camera": {"width_px": 1000, "height_px": 800, "fx_px": FX, "fy_px": FX,
                   "cx_px": 500.0, "cy_px": 400.0, "stereo_baseline_m": 0.5,
                   "body_from_camera": {"translation_m": [0.0, 0.0, 1.2]}},
        "frames": frames})


def write_maps(directory: Path) -> dict[str, Path]:
    """``a.osm`` (building "Alpha", way 1) and ``b.osm`` ("Beta", way 2) in ``directory``."""
    out = {}
    for key, name, way in (("a", "Alpha", 1), ("b", "Beta", 2)):
        out[key] = directory / f"{key}.osm"
        out[key].write_bytes(osm_file(name, way))
    return out
