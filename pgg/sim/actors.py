"""The moving and parked objects of a scenario: pedestrians and cars (ENU metres).

Pedestrians walk along the robot's route (some ahead of it, some towards it)
at a per-person speed, sideways offset from the centre line, and some stop for
a few seconds now and then. Cars are parked in slots beside the service ways
(parking aisles included), away from building footprints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely

from pgg.osm.map import OsmMap
from pgg.sim.config import ScenarioConfig
from pgg.sim.route import Route

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Pedestrians:
    """P pedestrians over N frames (parallel arrays).

    Attributes:
        xy: (P, N, 2) positions, ENU metres.
        speed_kmh: (P, N) true instantaneous speed, km/h (0 while stopped).
        present: (P, N) True while the person is on the route.
    """

    xy: FloatArray
    speed_kmh: FloatArray
    present: BoolArray

    def __len__(self) -> int:
        return int(self.xy.shape[0])


def spawn_pedestrians(route: Route, cfg: ScenarioConfig, t_s: FloatArray,
                      rng: np.random.Generator) -> Pedestrians:
    """Pedestrians along ``route`` for the frame times ``t_s`` (N,) seconds."""
    n_frames = len(t_s)
    count = max(int(rng.poisson(route.length_m / cfg.person_spacing_m)), 1)
    s0 = rng.uniform(0.0, route.length_m, count)
    direction = np.where(rng.random(count) < 0.5, 1.0, -1.0)
    v_kmh = rng.uniform(*cfg.person_speed_kmh, count)
    lateral = rng.uniform(-cfg.person_lateral_m, cfg.person_lateral_m, count)
    stops = rng.random(count) < cfg.person_stop_fraction
    moving = np.ones((count, n_frames), dtype=bool)
    duration = float(t_s[-1] - t_s[0]) if n_frames > 1 else 0.0
    for p in np.flatnonzero(stops):
        t = float(t_s[0]) + rng.exponential(cfg.person_stop_interval_s / 2.0)
        while t < t_s[0] + duration:
            length = rng.uniform(*cfg.person_stop_s)
            moving[p, (t_s >= t) & (t_s < t + length)] = False
            t += length + rng.exponential(cfg.person_stop_interval_s)
    speed = np.where(moving, v_kmh[:, None], 0.0)
    dt = np.diff(t_s, prepend=t_s[0])
    s = s0[:, None] + direction[:, None] * np.cumsum(speed / 3.6 * dt[None, :], axis=1)
    present = (s >= 0.0) & (s <= route.length_m)
    pos, heading, _ = route.at(s.reshape(-1))
    normal = np.column_stack([-np.sin(heading), np.cos(heading)])
    xy = pos + normal * np.repeat(lateral, n_frames)[:, None]
    return Pedestrians(xy=xy.reshape(count, n_frames, 2), speed_kmh=speed, present=present)


@dataclass(frozen=True)
class ParkedCars:
    """C parked cars.

    Attributes:
        xy: (C, 2) centre, ENU metres.
        heading_rad: (C,) direction of the car's length, rad CCW from East.
    """

    xy: FloatArray
    heading_rad: FloatArray

    def __len__(self) -> int:
        return len(self.heading_rad)


def park_cars(osm_map: OsmMap, cfg: ScenarioConfig, rng: np.random.Generator) -> ParkedCars:
    """Cars in slots beside every ``highway=service`` way, clear of buildings."""
    paths = osm_map.paths
    length, width = cfg.car_size_m[0], cfg.car_size_m[1]
    centres, headings = [], []
    for f in range(len(paths)):
        geom = paths.geoms[f]
        if paths.usage[f] != "service" or shapely.get_type_id(geom) != 1:
            continue
        line_len = float(geom.length)
        if line_len < cfg.car_slot_m:
            continue
        s = np.arange(cfg.car_slot_m / 2.0, line_len - cfg.car_slot_m / 2.0 + 1e-9,
                      cfg.car_slot_m)
        path_w = paths.width_m[f] if np.isfinite(paths.width_m[f]) else cfg.default_path_width_m
        for side in (1.0, -1.0):
            occupied = s[rng.random(len(s)) < cfg.car_occupancy]
            if not len(occupied):
                continue
            a = shapely.get_coordinates(shapely.line_interpolate_point(geom, occupied))
            b = shapely.get_coordinates(shapely.line_interpolate_point(
                geom, np.minimum(occupied + 0.5, line_len)))
            d = b - a
            heading = np.arctan2(d[:, 1], d[:, 0])
            normal = np.column_stack([-np.sin(heading), np.cos(heading)])
            centres.append(a + side * normal * (path_w / 2.0 + width / 2.0 + 0.3))
            headings.append(heading)
    if not centres:
        return ParkedCars(xy=np.zeros((0, 2)), heading_rad=np.zeros(0))
    xy, heading = np.concatenate(centres), np.concatenate(headings)
    clear = np.ones(len(xy), dtype=bool)
    if len(osm_map.buildings):
        near = osm_map.candidates("building", xy, length / 2.0 + 0.5)
        clear[near.obs_index] = False
    # keep the walkable ways free (a car across a footway would block the route)
    walk = [i for i in range(len(paths)) if paths.usage[i] in cfg.walkable_usages
            and paths.usage[i] != "service"]
    if walk:
        sub = osm_map.candidates("path", xy, width / 2.0 + 1.0)
        blocked = np.isin(sub.feature_index, walk)
        clear[sub.obs_index[blocked]] = False
    return ParkedCars(xy=xy[clear], heading_rad=heading[clear])


def car_corners(cars: ParkedCars, cfg: ScenarioConfig) -> FloatArray:
    """The 8 corners (C, 8, 3) of each car's box, ENU metres (z up from the ground)."""
    length, width, height = cfg.car_size_m
    lx = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * length / 2.0
    ly = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * width / 2.0
    lz = np.array([0, 0, 0, 0, 1, 1, 1, 1]) * height
    c, s = np.cos(cars.heading_rad)[:, None], np.sin(cars.heading_rad)[:, None]
    e = cars.xy[:, 0:1] + c * lx - s * ly
    n = cars.xy[:, 1:2] + s * lx + c * ly
    return np.stack([e, n, np.broadcast_to(lz, e.shape)], axis=2)
