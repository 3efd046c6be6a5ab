"""A short deterministic walk on an OSM map, rendered as robot windows.

This is the small scenario behind ``pgg demo``: a wheelchair-paced robot walks
along a mapped footway with a forward stereo camera, sees the building facades
that a horizontal ray reaches first (occlusion by other footprints), the way
under it, and one pedestrian walking ahead at a known speed. Poses carry GNSS
noise and depth carries the stereo error model; the windows are exactly the
wire model (:class:`pgg.schemas.Window`) that a robot sends.

Ground truth (which building keys were in view, the person's speed) is
returned next to the windows so a demo or a test can check the grounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely

from pgg.errors import InvalidInput
from pgg.geo.rotations import rpy_to_matrix
from pgg.osm.map import OsmMap
from pgg.schemas import CameraInfo, Detection, Frame, Pose, Window

WALKABLE = ("footway", "pedestrian", "path", "living_street", "service", "residential")


@dataclass(frozen=True)
class WalkConfig:
    """Parameters of the walk (SI units; the rig is the paper's class of stereo camera)."""

    seed: int = 7
    n_windows: int = 8
    window_s: float = 3.0
    frame_rate_hz: float = 5.0
    robot_speed_mps: float = 1.2
    person_speed_mps: float = 5.0 / 3.6
    person_lead_m: float = 6.0
    width_px: int = 2448
    height_px: int = 2048
    hfov_deg: float = 70.0
    baseline_m: float = 0.46
    camera_height_m: float = 1.2
    sigma_disp_px: float = 0.5
    gnss_sigma_m: float = 1.0
    max_range_m: float = 80.0
    n_rays: int = 41
    default_height_m: float = 10.0


@dataclass
class WalkTruth:
    """What really happened in each window."""

    building_keys: list[set[int]] = field(default_factory=list)
    path_key: int = -1
    person_speed_kmh: float = 0.0


def _route(osm_map: OsmMap, min_length_m: float) -> tuple[shapely.LineString, int]:
    """The walkable way with the most (named) buildings within 40 m, at least ``min_length_m``."""
    paths = osm_map.paths
    named = np.array([n is not None for n in osm_map.buildings.names], dtype=bool)
    best, best_score = -1, -1.0
    for i, geom in enumerate(paths.geoms):
        if paths.usage[i] not in WALKABLE or paths.is_area[i] or geom.length < min_length_m:
            continue
        samples = shapely.get_coordinates(geom.interpolate(np.linspace(0, geom.length, 8)))
        near = osm_map.candidates("building", samples, 40.0)
        near_features = np.unique(near.feature_index)
        score = len(near_features) + 5.0 * float(named[near_features].sum())
        if score > best_score:
            best, best_score = i, score
    if best < 0:
        raise InvalidInput("map", f"has no walkable way of at least {min_length_m:.0f} m")
    return paths.geoms[best], int(paths.keys[best])


def walk_windows(osm_map: OsmMap, config: WalkConfig | None = None,
                 ) -> tuple[list[Window], WalkTruth]:
    """Render the walk as windows plus their ground truth (deterministic per seed)."""
    cfg = config or WalkConfig()
    rng = np.random.default_rng(cfg.seed)
    duration = cfg.n_windows * cfg.window_s
    line, path_key = _route(osm_map, cfg.robot_speed_mps * duration + cfg.person_lead_m + 5.0)
    fx = cfg.width_px / 2.0 / math.tan(math.radians(cfg.hfov_deg) / 2.0)
    cx, cy = cfg.width_px / 2.0, cfg.height_px / 2.0
    camera = CameraInfo(width_px=cfg.width_px, height_px=cfg.height_px, fx_px=fx, fy_px=fx,
                        cx_px=cx, cy_px=cy, stereo_baseline_m=cfg.baseline_m)
    cam_dx = camera.body_from_camera.translation_m[0]
    gnss_bias = rng.normal(0.0, cfg.gnss_sigma_m, 2)
    truth = WalkTruth(path_key=path_key, person_speed_kmh=cfg.person_speed_mps * 3.6)
    heights = np.where(np.isnan(osm_map.buildings.height_m), cfg.default_height_m,
                       osm_map.buildings.height_m)
    windows: list[Window] = []
    dt = 1.0 / cfg.frame_rate_hz
    for w in range(cfg.n_windows):
        frames: list[Frame] = []
        seen: set[int] = set()
        t0 = w * cfg.window_s
        for t in np.arange(t0, t0 + cfg.window_s - 1e-9, dt):
            s = cfg.robot_speed_mps * t
            here, ahead = line.interpolate(s), line.interpolate(s + 1.0)
            yaw = math.atan2(ahead.y - here.y, ahead.x - here.x)
            cam = np.array([here.x + cam_dx * math.cos(yaw), here.y + cam_dx * math.sin(yaw)])
            gnss_bias = 0.98 * gnss_bias + rng.normal(0.0, 0.2 * cfg.gnss_sigma_m, 2)
            measured = np.array([here.x, here.y]) + gnss_bias
            lat, lon, alt = osm_map.frame.to_geodetic(
                [[measured[0], measured[1], 0.0]])[0]
            # the INS's attitude, in the ENU axes where the robot (thinks it) stands
            roll, pitch, yaw_local = osm_map.frame.local_rpy(
                lat, lon, rpy_to_matrix(0.0, 0.0, yaw + rng.normal(0, 0.01)))[0]
            pose = Pose(lat_deg=lat, lon_deg=lon, alt_m=alt, roll_rad=roll, pitch_rad=pitch,
                        yaw_rad=yaw_local, sigma_pos_m=cfg.gnss_sigma_m, sigma_yaw_rad=0.02)
            dets = _building_detections(osm_map, cfg, rng, cam, yaw, fx, heights, seen)
            dets += _ground_detections(cfg, rng, fx, line, s, yaw, cam, path_key, t)
            frames.append(Frame(t_s=float(t), pose=pose, detections=dets))
        truth.building_keys.append(seen)
        windows.append(Window(
            robot_id="demo-wheelchair", recording_id=f"demo-walk-{cfg.seed}",
            window_id=f"demo-walk-{cfg.seed}/{w:04d}", seq=w, t_start_s=t0,
            t_end_s=t0 + cfg.window_s, camera=camera, frames=frames,
            description="A person is walking along a paved path near some buildings."))
    return windows, truth


def _stereo_depth(cfg: WalkConfig, rng: np.random.Generator, fx: float, z: float) -> float:
    sigma = z * z * cfg.sigma_disp_px / (fx * cfg.baseline_m)
    return float(max(0.5, z + rng.normal(0.0, sigma)))


def _building_detections(osm_map: OsmMap, cfg: WalkConfig, rng: np.random.Generator,
                         cam: np.ndarray, yaw: float, fx: float, heights: np.ndarray,
                         seen: set[int]) -> list[Detection]:
    """One detection per footprint that some ray across the field of view reaches first."""
    half = math.radians(cfg.hfov_deg) / 2.0 * 0.95
    rel = np.linspace(-half, half, cfg.n_rays)
    hit, rng_m = osm_map.first_hit("building", np.tile(cam, (cfg.n_rays, 1)), yaw + rel,
                                   cfg.max_range_m)
    dets: list[Detection] = []
    cx, cy = cfg.width_px / 2.0, cfg.height_px / 2.0
    for feature in np.unique(hit[hit >= 0]):
        sel = hit == feature
        if sel.sum() < 2:  # a sliver of a facade is not a detection
            continue
        rays = rel[sel]
        depth = float(np.median(rng_m[sel] * np.cos(rays)))
        u0 = cx - fx * math.tan(rays.max())
        u1 = cx - fx * math.tan(rays.min())
        top = cy - fx * (heights[feature] - cfg.camera_height_m) / depth
        bottom = cy + fx * cfg.camera_height_m / depth
        key = int(osm_map.buildings.keys[feature])
        seen.add(key)
        # The detector's depth is the median stereo depth over the facade's mask.
        dets.append(Detection(
            label="building", score=0.9,
            bbox_xyxy_px=(max(0.0, u0), max(0.0, top),
                          min(float(cfg.width_px - 1), u1), min(float(cfg.height_px - 1), bottom)),
            depth_m=_stereo_depth(cfg, rng, fx, depth), track_id=f"b{key}"))
    return dets


def _ground_detections(cfg: WalkConfig, rng: np.random.Generator, fx: float,
                       line: shapely.LineString, s: float, yaw: float, cam: np.ndarray,
                       path_key: int, t: float) -> list[Detection]:
    """The way 5 m ahead of the robot and the pedestrian walking ahead on it."""
    cx, cy, h = cfg.width_px / 2.0, cfg.height_px / 2.0, cfg.camera_height_m
    dets = []
    z_path = 5.0
    v_path = cy + fx * h / z_path
    dets.append(Detection(label="path", score=0.85,
                          bbox_xyxy_px=(cx - 400, v_path - 60, cx + 400, v_path + 60),
                          depth_m=_stereo_depth(cfg, rng, fx, z_path),
                          track_id=f"p{path_key}"))
    lead = cfg.person_lead_m + (cfg.person_speed_mps - cfg.robot_speed_mps) * t
    person = line.interpolate(s + lead)
    rel = np.array([person.x, person.y]) - cam
    z = float(rel[0] * math.cos(yaw) + rel[1] * math.sin(yaw))
    x_right = float(rel[0] * math.sin(yaw) - rel[1] * math.cos(yaw))
    if z > 1.0 and abs(x_right / z) < math.tan(math.radians(cfg.hfov_deg) / 2.0):
        u = cx + fx * x_right / z
        foot, head = cy + fx * h / z, cy - fx * (1.75 - h) / z
        width = fx * 0.5 / z
        dets.append(Detection(label="person", score=0.95,
                              bbox_xyxy_px=(u - width / 2, head, u + width / 2, foot),
                              depth_m=_stereo_depth(cfg, rng, fx, z), track_id="person-1"))
    return dets
