"""Simulate a recording on any OSM map: windows a robot sends plus their ground truth.

The robot walks a random route along mapped walkable ways at wheelchair pace;
poses at the frame rate carry a Gauss-Markov GNSS bias, white GNSS noise and a
wandering heading error; the forward stereo camera sees building facades
(occlusion by other footprints), paths on the ground, pedestrians and parked
cars; the detector adds misses, false positives, box jitter, stereo depth
noise, mask bleed and id switches (see :mod:`pgg.sim.detector`). Each window
is exactly :class:`pgg.schemas.Window`; its truth is one JSON-ready dict
(keys in :data:`TRUTH_KEYS`). Deterministic per seed: every random source has
its own stream, so switching one noise off leaves the others unchanged.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter

from pgg.errors import InvalidInput
from pgg.geo.rotations import rpy_to_matrix
from pgg.osm.features import key_to_id
from pgg.osm.map import OsmMap
from pgg.schemas import Detection, Frame, Pose, Window
from pgg.sim.actors import car_corners, park_cars, spawn_pedestrians
from pgg.sim.camera import CameraTrack
from pgg.sim.config import ScenarioConfig
from pgg.sim.describe import describe
from pgg.sim.detector import TrackState, detect
from pgg.sim.render import Renderer
from pgg.sim.route import build_graph, random_route, smooth_heading
from pgg.sim.sightings import BUILDING, CAR, KIND_LABELS, PATH, PERSON, Sightings
from pgg.state.store import RecordingKey

FloatArray = npt.NDArray[np.float64]

TRUTH_KEYS = ("window_id", "buildings_visible", "paths_visible", "path_under_robot",
              "detections", "persons", "car_count", "robot_enu")
"""Keys of every truth record, in order."""


@dataclass(frozen=True)
class Recording:
    """A simulated recording: windows and one truth dict per window (same order)."""

    windows: list[Window]
    truth: list[dict[str, Any]]


def _gauss_markov(rng: np.random.Generator, n: int, dims: int, sigma: float, tau_s: float,
                  dt: float) -> FloatArray:
    """First-order Gauss-Markov samples (n, dims), stationary 1-sigma ``sigma``."""
    phi = math.exp(-dt / tau_s)
    e = rng.normal(0.0, 1.0, (n, dims)) * sigma * math.sqrt(1.0 - phi * phi)
    x0 = rng.normal(0.0, 1.0, dims) * sigma
    out: FloatArray = np.asarray(lfilter([1.0], [1.0, -phi], e, axis=0, zi=(phi * x0)[None, :])[0],
                                 dtype=np.float64)
    return out


#: Most windows one :func:`simulate` call makes (a day of 3-s windows): the recording
#: is built in memory, and 1e9 minutes asked numpy for 8.7 TiB.
MAX_WINDOWS = 28_800


def simulate(osm_map: OsmMap, config: ScenarioConfig | None = None, *, seed: int,
             minutes: float, recording_id: str | None = None) -> Recording:
    """Simulate ``minutes`` of recording on ``osm_map``.

    Args:
        osm_map: any map with buildings and walkable ways.
        config: scenario and noise parameters (default :class:`ScenarioConfig`).
        seed: the random seed; the same seed gives the identical recording.
        minutes: recording length, minutes (> 0); rounded to whole windows.
        recording_id: default ``f"sim-{seed}"``.

    Raises:
        InvalidInput: ``seed`` not an integer >= 0; ``minutes`` <= 0, not finite or
            over :data:`MAX_WINDOWS` windows; ``map`` without buildings
            or without a connected walkable network of at least 20 m.
    """
    cfg = config or ScenarioConfig()
    if not isinstance(minutes, int | float) or not math.isfinite(minutes) or minutes <= 0:
        raise InvalidInput("minutes", f"must be a finite number > 0, got {minutes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidInput("seed", f"must be an integer >= 0, got {seed!r}")
    n_win = max(round(minutes * 60.0 / cfg.window_s), 1)
    if n_win > MAX_WINDOWS:
        raise InvalidInput("minutes", f"at most {MAX_WINDOWS * cfg.window_s / 60.0:g} "
                           f"({MAX_WINDOWS} windows of {cfg.window_s:g} s), got {minutes!r}")
    if len(osm_map.buildings) == 0:
        raise InvalidInput("map", "has no buildings")
    rec_id = f"sim-{seed}" if recording_id is None else recording_id
    # the gateway's rules for the ids, checked here: a recording it refuses window by
    # window (422) or could not name in its REST paths is no use
    RecordingKey(cfg.robot_id, rec_id)
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(9)]
    r_route, r_people, r_cars, r_gnss, r_head, r_det, r_fp, r_path, r_clutter = streams
    graph = build_graph(osm_map, cfg.walkable_usages)
    fpw = cfg.frames_per_window
    dt = 1.0 / cfg.frame_rate_hz
    k = np.arange(n_win * fpw)
    t = (k // fpw) * cfg.window_s + (k % fpw) * dt
    speed = float(r_route.uniform(*cfg.robot_speed_mps))
    route = random_route(osm_map, graph, speed * float(t[-1]) + 2.0 * cfg.person_range_m,
                         r_route, start_range_m=cfg.building_range_m)
    xy, heading, way = route.at(speed * t)
    yaw = smooth_heading(heading, round(cfg.frame_rate_hz))
    peds = spawn_pedestrians(route, cfg, t, r_people)
    cars = park_cars(osm_map, cfg, r_cars)
    corners = car_corners(cars, cfg)

    pos_err = _gauss_markov(r_gnss, len(t), 2, cfg.gnss_bias_sigma_m, cfg.gnss_bias_tau_s, dt) \
        + r_gnss.normal(0.0, 1.0, (len(t), 2)) * cfg.gnss_white_sigma_m
    yaw_err = _gauss_markov(r_head, len(t), 1, math.radians(cfg.heading_sigma_deg),
                            cfg.heading_tau_s, dt)[:, 0]
    measured = xy + pos_err
    geo = osm_map.frame.to_geodetic(np.column_stack([measured, np.zeros(len(t))]))
    yaw_meas = (yaw + yaw_err + np.pi) % (2.0 * np.pi) - np.pi
    # the body is level in the map frame; the INS reports its attitude in the ENU
    # axes where it (thinks it) stands
    rpy_meas = osm_map.frame.local_rpy(geo[:, 0], geo[:, 1], rpy_to_matrix(0.0, 0.0, yaw_meas))
    sigma_pos = max(math.hypot(cfg.gnss_bias_sigma_m, cfg.gnss_white_sigma_m), 0.01)
    sigma_yaw = max(math.radians(cfg.heading_sigma_deg), 1e-4)

    renderer = Renderer(osm_map, cfg)
    camera = cfg.camera_info()
    state = TrackState()
    windows: list[Window] = []
    truth: list[dict[str, Any]] = []
    for w in range(n_win):
        sl = np.arange(w * fpw, (w + 1) * fpw)
        cam = CameraTrack.from_body(cfg, xy[sl], yaw[sl], way[sl])
        hit, fan_rng = renderer.fan(cam)
        s_paths, path_vis = renderer.paths(cam, fan_rng, r_path)
        facades = renderer.clutter(hit, fan_rng, r_clutter)
        seen = Sightings.concat([renderer.buildings(cam, facades, fan_rng), s_paths,
                                 renderer.persons(cam, peds, sl),
                                 renderer.cars(cam, cars, corners)])
        det = detect(cfg, r_det, r_fp, seen, fpw, state)
        per_frame: list[list[Detection]] = [[] for _ in range(fpw)]
        for i, tid in enumerate(det.track_id):
            b = det.bbox[i]
            per_frame[int(det.frame[i])].append(Detection(
                label=KIND_LABELS[int(det.kind[i])], score=round(float(det.score[i]), 3),
                bbox_xyxy_px=(round(float(b[0]), 1), round(float(b[1]), 1),
                              round(float(b[2]), 1), round(float(b[3]), 1)),
                depth_m=round(float(det.depth_m[i]), 2), track_id=tid))
        frames = [Frame(
            t_s=round(float(t[j]), 3),
            pose=Pose(lat_deg=round(float(geo[j, 0]), 7), lon_deg=round(float(geo[j, 1]), 7),
                      alt_m=round(float(geo[j, 2]), 2),
                      roll_rad=round(float(rpy_meas[j, 0]), 6),
                      pitch_rad=round(float(rpy_meas[j, 1]), 6),
                      yaw_rad=round(float(rpy_meas[j, 2]), 5),
                      sigma_pos_m=round(sigma_pos, 3), sigma_yaw_rad=round(sigma_yaw, 5)),
            detections=per_frame[i]) for i, j in enumerate(sl)]
        mid = fpw // 2
        at_mid = seen.frame == mid
        walking = int(np.sum(peds.speed_kmh[seen.obj[at_mid & (seen.kind == PERSON)],
                                             sl[mid]] > 0))
        persons_mid = int(np.sum(at_mid & (seen.kind == PERSON)))
        cars_mid = at_mid & (seen.kind == CAR)
        under = int(Counter(way[sl].tolist()).most_common(1)[0][0])
        text = describe(walking=walking, standing=persons_mid - walking,
                        usage=osm_map.paths.usage[under], surface=osm_map.paths.surface[under],
                        buildings=int(np.sum(at_mid & (seen.kind == BUILDING))),
                        cars=int(cars_mid.sum()), cars_right=int(np.sum(seen.side[cars_mid] > 0)))
        window_id = f"{rec_id}/{w:04d}"
        windows.append(Window(robot_id=cfg.robot_id, recording_id=rec_id, window_id=window_id,
                              seq=w, t_start_s=round(float(t[sl[0]]), 3),
                              t_end_s=round(float(t[sl[0]]) + cfg.window_s, 3), camera=camera,
                              frames=frames, description=text))
        truth.append(_truth(osm_map, window_id, seen, det, path_vis, way[sl], under, peds,
                            t[sl], xy[sl], sl))
    return Recording(windows=windows, truth=truth)


def _truth(osm_map: OsmMap, window_id: str, seen: Sightings, det: Any,
           path_vis: list[set[int]], ways: npt.NDArray[np.int64], under: int, peds: Any,
           t: FloatArray, xy: FloatArray, sl: npt.NDArray[np.int64]) -> dict[str, Any]:
    bkeys, pkeys = osm_map.buildings.keys, osm_map.paths.keys
    buildings = sorted({key_to_id(int(bkeys[o])) for o in seen.obj[seen.kind == BUILDING]})
    path_set = set().union(*path_vis) | set(ways.tolist())
    paths = sorted(key_to_id(int(pkeys[p])) for p in path_set)
    detections: dict[str, dict[str, Any]] = {}
    persons: dict[str, dict[str, Any]] = {}
    for i, tid in enumerate(det.track_id):
        kind, obj = int(det.kind[i]), int(det.obj[i])
        osm_id: str | None = None
        if obj < 0:
            name = None
        elif kind == BUILDING:
            name = osm_id = key_to_id(int(bkeys[obj]))
        elif kind == PATH:
            name = osm_id = key_to_id(int(pkeys[obj]))
        elif kind == PERSON:
            name = f"person-{obj}"
            f = int(det.frame[i])
            rec = persons.setdefault(tid, {"person": name, "t_s": [], "speed_kmh": []})
            rec["t_s"].append(round(float(t[f]), 3))
            rec["speed_kmh"].append(round(float(peds.speed_kmh[obj, sl[f]]), 3))
        else:
            name = f"car-{obj}"
        detections.setdefault(tid, {"label": KIND_LABELS[kind], "osm_id": osm_id,
                                    "object": name})
    cars = {int(o) for o in seen.obj[seen.kind == CAR]}
    return {"window_id": window_id, "buildings_visible": buildings, "paths_visible": paths,
            "path_under_robot": key_to_id(int(pkeys[under])), "detections": detections,
            "persons": persons, "car_count": len(cars),
            "robot_enu": [[round(float(e), 2), round(float(n), 2)] for e, n in xy]}
