"""A pose's attitude is in the East-North-Up axes where the robot stands, not in the
map frame's: on a large map the two turn against each other (the vertical tilts and
the meridians converge, ~1.6e-4 rad per km from the map's origin). Golden values
come from PROJ's own topocentric frame centred on the robot, not from pgg's frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pyproj import Transformer

from pgg.geo import EnuFrame
from pgg.geo.rotations import rpy_to_matrix
from pgg.grounding.window import RecordingState, ground_window
from pgg.osm import load_map
from pgg.schemas import parse_window

LAT0, LON0 = 47.0, 9.5
#: a robot 0.5 deg (38 km) east and 0.2 deg (22 km) north of the origin
LAT, LON, ALT = 47.2, 10.0, 480.0


def _robot_local_to_geodetic(lat: float, lon: float, alt: float,
                             enu: np.ndarray) -> np.ndarray:
    """(N, 3) local ENU offsets (m) at the robot -> (N, 3) lat, lon, alt, by PROJ."""
    to_local = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
        "+step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat} +lon_0={lon} +h_0={alt}")
    lon_out, lat_out, alt_out = to_local.transform(enu[:, 0], enu[:, 1], enu[:, 2],
                                                   direction="INVERSE")
    return np.column_stack([lat_out, lon_out, alt_out])


def test_local_axes_match_proj_topocentric_frames() -> None:
    frame = EnuFrame(LAT0, LON0, 0.0)
    axes = frame.from_local_axes([LAT0, LAT], [LON0, LON])
    assert axes.shape == (2, 3, 3)
    np.testing.assert_allclose(axes[0], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(axes[1] @ axes[1].T, np.eye(3), atol=1e-14)
    # 100 m along each local axis at the robot, through PROJ, then into the map frame
    offsets = 100.0 * np.eye(3)
    geo = _robot_local_to_geodetic(LAT, LON, ALT, np.vstack([np.zeros(3), offsets]))
    enu = frame.from_geodetic(geo[:, 0], geo[:, 1], geo[:, 2])
    want = (enu[1:] - enu[0]).T / 100.0  # columns: local east, north, up in map axes
    np.testing.assert_allclose(axes[1], want, atol=1e-9)
    # the turn is what a map this size makes: several mrad
    turned = np.degrees(np.arccos(np.clip((np.trace(axes[1]) - 1.0) / 2.0, -1.0, 1.0)))
    assert 0.3 < turned < 0.7


def test_local_rpy_inverts_the_turn() -> None:
    frame = EnuFrame(LAT0, LON0, 0.0)
    world = rpy_to_matrix([0.01, -0.02], [0.03, 0.0], [1.2, -2.9])
    rpy = frame.local_rpy([LAT, LAT0], [LON, LON0], world)
    back = frame.from_local_axes([LAT, LAT0], [LON, LON0]) @ rpy_to_matrix(*rpy.T)
    np.testing.assert_allclose(back, world, atol=1e-14)
    np.testing.assert_allclose(rpy[1], [-0.02, 0.0, -2.9], atol=1e-14)  # at the origin


def _two_place_map(path: Path) -> Path:
    """Two short footways 0.5 deg of longitude apart (the map's origin between them)."""
    nodes, ways = [], []
    for k, (lat, lon) in enumerate(((LAT0 - 0.2, 9.0), (LAT, LON))):
        a, b = 10 * k + 1, 10 * k + 2
        nodes += [f'<node id="{a}" lat="{lat:.7f}" lon="{lon - 0.001:.7f}"/>',
                  f'<node id="{b}" lat="{lat:.7f}" lon="{lon + 0.001:.7f}"/>']
        ways.append(f'<way id="{100 + k}"><nd ref="{a}"/><nd ref="{b}"/>'
                    '<tag k="highway" v="footway"/></way>')
    path.write_text('<?xml version="1.0"?>\n<osm version="0.6">\n' + "\n".join(nodes + ways)
                    + "\n</osm>\n", encoding="utf-8")
    return path


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_a_person_far_from_the_map_origin_is_placed_where_proj_puts_it(
        tmp_path: Path, yaw: float) -> None:
    """A person 30 m ahead of a robot 38 km east of the map's origin, seen through the
    default forward camera at its principal point: the stored position is PROJ's to a
    centimetre (without the turn it was 0.15-0.19 m off)."""
    osm_map = load_map(_two_place_map(tmp_path / "two.osm"))
    z = 30.0
    camera = {"width_px": 2448, "height_px": 2048, "fx_px": 1750.0, "fy_px": 1750.0,
              "cx_px": 1224.0, "cy_px": 1024.0}
    box = [1224.0 - 40.0, 1024.0 - 100.0, 1224.0 + 40.0, 1024.0 + 100.0]
    window = parse_window({
        "robot_id": "r", "recording_id": "far", "window_id": "far/0", "seq": 0,
        "t_start_s": 0.0, "t_end_s": 0.1, "camera": camera,
        "frames": [{"t_s": t, "pose": {"lat_deg": LAT, "lon_deg": LON, "alt_m": ALT,
                                       "yaw_rad": yaw, "sigma_pos_m": 0.5},
                    "detections": [{"label": "person", "score": 0.9, "bbox_xyxy_px": box,
                                    "depth_m": z, "point_px": [1224.0, 1024.0],
                                    "track_id": "p"}]}
                   for t in (0.0, 0.05, 0.1)]})
    _, state = ground_window(osm_map, window, RecordingState())
    (person,) = state.persons.values()
    got = np.array(person.z_enu[-1])
    # the truth: the optical axis at the principal point, from the camera mount, in
    # the robot's own ENU axes (REP-103 body: x forward, y left, z up), through PROJ
    mount = window.camera.body_from_camera
    from pgg.geo.transforms import Rigid

    rig = Rigid.from_quaternion(list(mount.translation_m), list(mount.rotation_xyzw))
    body = rig.translation + rig.rotation @ np.array([0.0, 0.0, z])
    local = rpy_to_matrix(0.0, 0.0, yaw)[0] @ body
    geo = _robot_local_to_geodetic(LAT, LON, ALT, np.vstack([local]))
    want = osm_map.frame.from_geodetic(geo[:, 0], geo[:, 1], geo[:, 2])[0, :2]
    assert np.abs(osm_map.frame.from_geodetic([LAT], [LON], [ALT])[0, 0]) > 30_000
    np.testing.assert_allclose(got, want, atol=0.01)
