"""Truth and detections against independent geometry (shapely, pgg.geo), noise off."""

from __future__ import annotations

import math

import numpy as np
import shapely

from pgg.geo import CameraModel, Rigid, project_pixels, rpy_to_matrix
from pgg.osm import OsmMap, id_to_key
from pgg.schemas import Window
from pgg.sim import Recording
from pgg.sim.render import TYPICAL_WIDTH_M


def _camera_xy(window: Window, osm_map: OsmMap) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres (F, 2) ENU and yaws (F,) from the (exact) poses."""
    poses = [f.pose for f in window.frames]
    enu = osm_map.frame.from_geodetic([p.lat_deg for p in poses], [p.lon_deg for p in poses],
                                      [p.alt_m for p in poses])[:, :2]
    yaw = np.array([p.yaw_rad for p in poses])
    dx = window.camera.body_from_camera.translation_m[0]
    return enu + dx * np.column_stack([np.cos(yaw), np.sin(yaw)]), yaw


def test_visible_buildings_are_in_sight(exact: Recording, vaduz: OsmMap) -> None:
    geoms = vaduz.buildings.geoms
    index = {int(k): i for i, k in enumerate(vaduz.buildings.keys)}
    tree = shapely.STRtree(geoms)
    half_fov = math.radians(35.0)
    checked = 0
    for window, truth in zip(exact.windows[::3], exact.truth[::3], strict=True):
        cams, yaws = _camera_xy(window, vaduz)
        for osm_id in truth["buildings_visible"]:
            b = index[id_to_key(osm_id)]
            edge = shapely.segmentize(shapely.boundary(geoms[b]), 0.5)
            pts = shapely.get_coordinates(edge)
            ok = False
            for cam, yaw in zip(cams[::6], yaws[::6], strict=True):
                rel = pts - cam
                bearing = np.arctan2(rel[:, 1], rel[:, 0]) - yaw
                bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
                dist = np.hypot(rel[:, 0], rel[:, 1])
                sel = (np.abs(bearing) < half_fov) & (dist < 200.0) & (dist > 0.5)
                if not sel.any():
                    continue
                ends = cam + rel[sel] * ((dist[sel] - 0.05) / dist[sel])[:, None]
                segs = shapely.linestrings(np.stack([np.tile(cam, (len(ends), 1)), ends], 1))
                qi, gi = tree.query(segs, predicate="intersects")
                blocked = np.zeros(len(segs), dtype=bool)
                blocked[qi[gi != b]] = True
                if not blocked.all():
                    ok = True
                    break
            assert ok, f"{window.window_id}: {osm_id} is hidden in every checked frame"
            checked += 1
    assert checked > 30


def _back_project(window: Window, osm_map: OsmMap, label: str,
                  ) -> tuple[np.ndarray, list[str]]:
    cam = window.camera
    model = CameraModel(cam.width_px, cam.height_px, cam.fx_px, cam.fy_px, cam.cx_px,
                        cam.cy_px, stereo_baseline_m=cam.stereo_baseline_m)
    body_from_camera = Rigid.from_quaternion(cam.body_from_camera.translation_m,
                                             cam.body_from_camera.rotation_xyzw)
    points, ids = [], []
    for frame in window.frames:
        dets = [d for d in frame.detections if d.label == label]
        if not dets:
            continue
        p = frame.pose
        body = osm_map.frame.from_geodetic([p.lat_deg], [p.lon_deg], [p.alt_m])[0]
        uv = np.array([[(d.bbox_xyxy_px[0] + d.bbox_xyxy_px[2]) / 2,
                        (d.bbox_xyxy_px[1] + d.bbox_xyxy_px[3]) / 2] for d in dets])
        proj = project_pixels(osm_map.frame, model, body_from_camera,
                              rpy_to_matrix([0.0], [0.0], [p.yaw_rad])[0], body, uv,
                              [d.depth_m for d in dets], depth_source="stereo",
                              sigma_pos_m=0.0, sigma_yaw_rad=0.0)
        points.append(proj.point_enu[:, :2])
        ids.extend(str(d.track_id) for d in dets)
    return (np.concatenate(points) if points else np.zeros((0, 2))), ids


def test_building_boxes_back_project_onto_their_footprint(exact: Recording,
                                                          vaduz: OsmMap) -> None:
    index = {int(k): i for i, k in enumerate(vaduz.buildings.keys)}
    dists = []
    for window, truth in zip(exact.windows, exact.truth, strict=True):
        pts, ids = _back_project(window, vaduz, "building")
        geoms = vaduz.buildings.geoms[[index[id_to_key(truth["detections"][t]["osm_id"])]
                                       for t in ids]]
        dists.append(shapely.distance(shapely.points(pts), geoms))
    d = np.concatenate(dists)
    assert len(d) > 1000
    assert np.quantile(d, 0.95) < 1.0
    assert d.max() < 4.0


def test_path_boxes_back_project_onto_their_way(exact: Recording, vaduz: OsmMap) -> None:
    index = {int(k): i for i, k in enumerate(vaduz.paths.keys)}
    paths = vaduz.paths
    own = 0
    spread = 0.0
    for window, truth in zip(exact.windows, exact.truth, strict=True):
        pts, ids = _back_project(window, vaduz, "path")
        feats = [index[id_to_key(truth["detections"][t]["osm_id"])] for t in ids]
        typical = np.array([TYPICAL_WIDTH_M.get(paths.usage[f], 3.0) for f in feats])
        width = np.where(np.isfinite(paths.width_m[feats]), paths.width_m[feats], typical)
        d = shapely.distance(shapely.points(pts), paths.geoms[feats])
        # on the way's surface (across its width), not only on the centre line
        assert np.all(d < width / 2 + 0.5), window.window_id
        spread += float(np.mean(d)) if len(d) else 0.0
        under = truth["path_under_robot"]
        own += under in {truth["detections"][t]["osm_id"] for t in ids}
    assert own >= 0.8 * len(exact.windows)  # the way under the robot is seen ahead of it
    assert spread / len(exact.windows) > 0.3  # points spread across the width
