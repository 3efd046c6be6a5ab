"""What the camera really sees in one window: the renderer of true sightings.

A sighting is one (frame, object) pair that is in the field of view, in range
and not hidden behind a building, with its exact image box and optical-frame
depth. Everything is vectorized over the window's frames: one ``first_hit``
call casts the whole ray fan of every frame, one more checks the line of sight
to every pedestrian and car candidate.

:class:`Renderer` casts buildings, persons and cars here and paths in its base
class :class:`pgg.sim.path_render.PathRendering`; the :class:`Sightings` arrays
and kind codes live in :mod:`pgg.sim.sightings`, the :class:`CameraTrack` and
pixel projection in :mod:`pgg.sim.camera`. Their names are re-exported here.

Frames: ENU world (metres, z up from the ground plane), REP-103 body, optical
camera (x right, y down, z forward); pixels (u right, v down).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from pgg.osm.map import OsmMap
from pgg.sim.actors import ParkedCars, Pedestrians
from pgg.sim.camera import CameraTrack, clip_boxes, pixels
from pgg.sim.config import ScenarioConfig
from pgg.sim.path_render import PATH_BOX_PAD_PX, PATH_SAMPLE_M, TYPICAL_WIDTH_M, PathRendering
from pgg.sim.sightings import BUILDING, CAR, KIND_LABELS, PATH, PERSON, Sightings

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

CASCADE_M = (25.0, 75.0)
"""Stage ends of the ray cast (see :meth:`Renderer._cascade`), metres."""


def _groups(key: IntArray) -> tuple[IntArray, IntArray, IntArray]:
    """Sort order, group starts (into the sorted order) and group id of each sorted row."""
    order = np.argsort(key, kind="stable")
    ks = key[order]
    head = np.ones(len(ks), dtype=bool)
    head[1:] = ks[1:] != ks[:-1]
    return order, np.flatnonzero(head), np.cumsum(head) - 1


class Renderer(PathRendering):
    """Casts a scenario into per-window sightings (holds the per-map precomputation)."""

    def __init__(self, osm_map: OsmMap, cfg: ScenarioConfig) -> None:
        self.map, self.cfg = osm_map, cfg
        b = osm_map.buildings
        self.heights = np.where(np.isfinite(b.height_m) & (b.height_m > 0), b.height_m,
                                cfg.default_building_height_m)
        half = np.radians(cfg.hfov_deg) / 2.0
        n_rays = int(np.ceil(2.0 * half / np.radians(cfg.ray_step_deg))) + 1
        self.rel = np.linspace(half, -half, n_rays)  # left edge of the image first
        self.step = float(self.rel[0] - self.rel[1])
        self._sample_paths(osm_map, cfg)

    # -- buildings ---------------------------------------------------------------

    def fan(self, cam: CameraTrack) -> tuple[IntArray, FloatArray]:
        """Ray fan of every frame: first building hit (F, R) (-1 none) and range (F, R) m."""
        f_n, r_n = len(cam.axis_az), len(self.rel)
        az = (cam.axis_az[:, None] + self.rel[None, :]).reshape(-1)
        org = np.repeat(cam.centre[:, :2], r_n, axis=0)
        hit, rng = self._cascade(org, az)
        hit, rng = hit.reshape(f_n, r_n), rng.reshape(f_n, r_n)
        inside = self.map.candidates("building", cam.centre[:, :2], 0.0)
        for f, b in zip(inside.obs_index.tolist(), inside.feature_index.tolist(), strict=True):
            hit[f, hit[f] == b] = -1  # inside a passage: its own walls are not a facade
        return hit, rng

    def clutter(self, hit: IntArray, rng_m: FloatArray, rng: np.random.Generator) -> IntArray:
        """The building hits (F, R) left once unmapped clutter is in the way.

        OSM maps footprints, not what stands between them: street trees, parked
        vans, bus shelters, signs, hedges and the slope of the street hide most
        facades farther than a few blocks, which the footprint ray cast alone
        would show out to 200 m. Clutter is modelled as Beer-Lambert attenuation:
        each ray of a window meets its first unmapped occluder at an
        exponentially distributed range of mean ``clutter_free_path_m``, fixed
        for the window (the scene barely changes in 3 s) and drawn afresh for
        the next. A facade hit beyond it is not seen; the rays it loses count as
        hidden (:meth:`buildings`), so a half-hidden facade is missed more often.
        Clutter stands above the ground only at points: the ground behind it
        (paths) is still seen.
        """
        if not math.isfinite(self.cfg.clutter_free_path_m):
            return hit
        block: FloatArray = np.asarray(rng.exponential(self.cfg.clutter_free_path_m,
                                                       hit.shape[1]), dtype=np.float64)
        out: IntArray = np.where(rng_m > block[None, :], -1, hit)
        return out

    def _cascade(self, org: FloatArray, az: FloatArray) -> tuple[IntArray, FloatArray]:
        """``first_hit`` out to the building range, cast in stages of growing length.

        Most rays hit a facade within a few tens of metres; only the rays that
        missed are cast on, from where the previous stage ended. A long ray's
        index query costs far more than a short one's, so this is ~4x faster
        than one 200 m cast and gives the same first hits.
        """
        hit = np.full(len(az), -1, dtype=np.int64)
        rng = np.full(len(az), np.inf)
        todo = np.arange(len(az))
        start = 0.0
        unit = np.column_stack([np.cos(az), np.sin(az)])
        for stop in (*[s for s in CASCADE_M if s < self.cfg.building_range_m],
                     self.cfg.building_range_m):
            if not len(todo):
                break
            h, r = self.map.first_hit("building", org[todo] + start * unit[todo], az[todo],
                                      stop - start)
            got = h >= 0
            hit[todo[got]], rng[todo[got]] = h[got], r[got] + start
            todo, start = todo[~got], stop
        return hit, rng

    def buildings(self, cam: CameraTrack, hit: IntArray, rng: FloatArray) -> Sightings:
        """Facades that at least ``min_facade_rays`` rays reach first."""
        cfg = self.cfg
        fi, ri = np.nonzero(hit >= 0)
        if not len(fi):
            return Sightings.empty()
        feat, r = hit[fi, ri], rng[fi, ri]
        az = cam.axis_az[fi] + self.rel[ri]
        ground = np.column_stack([cam.centre[fi, :2] + r[:, None] * np.column_stack(
            [np.cos(az), np.sin(az)]), np.zeros(len(fi))])
        roof = ground.copy()
        roof[:, 2] = self.heights[feat]
        pg, pr = cam.optical(ground, fi), cam.optical(roof, fi)
        u, v_bottom = pixels(cfg, pg)
        _, v_top = pixels(cfg, pr)
        order, starts, gid = _groups(fi * len(self.heights) + feat)
        count = np.diff(np.append(starts, len(order)))
        us, zs = u[order], pg[order, 2]
        u0, u1 = np.minimum.reduceat(us, starts), np.maximum.reduceat(us, starts)
        y0 = np.minimum.reduceat(v_top[order], starts)
        y1 = np.maximum.reduceat(v_bottom[order], starts)
        # depth: the facade point on the ray nearest the box centre column
        uc = 0.5 * (u0 + u1)
        off = np.abs(us - uc[gid])
        pick = np.lexsort((off, gid))
        first = np.ones(len(pick), dtype=bool)
        first[1:] = gid[pick][1:] != gid[pick][:-1]
        centre_row = pick[first]
        depth, side = zs[centre_row], pg[order][centre_row, 0]
        frame, obj = fi[order][starts], feat[order][starts]
        # median range per group: sort ranges within groups, take the middle element
        within = np.lexsort((r[order], gid))
        median_r = r[order][within][starts + (count - 1) // 2]
        pad = 0.5 * cfg.focal_px * self.step
        box = np.column_stack([u0 - pad, y0, u1 + pad, y1])
        box = clip_boxes(cfg, box)
        lo, hi = self.map.angular_extent("building", obj, cam.centre[frame, :2])
        k = np.round((0.5 * (lo + hi) - cam.axis_az[frame]) / (2.0 * np.pi))
        half = self.rel[0]
        span = (np.clip(hi - cam.axis_az[frame] - 2 * np.pi * k, -half, half)
                - np.clip(lo - cam.axis_az[frame] - 2 * np.pi * k, -half, half))
        expected = np.maximum(span / self.step, 1.0)
        hidden = np.clip(1.0 - count / expected, 0.0, 1.0)
        keep = (count >= cfg.min_facade_rays) & (box[:, 2] - box[:, 0] >= 1.0) & \
            (box[:, 3] - box[:, 1] >= 1.0) & (depth > 0.1)
        return Sightings(frame=frame[keep], kind=np.full(int(keep.sum()), BUILDING),
                         obj=obj[keep], bbox=box[keep], depth_m=depth[keep],
                         range_frac=median_r[keep] / cfg.building_range_m,
                         hidden_frac=hidden[keep], side=side[keep])

    # -- persons and cars ----------------------------------------------------------

    def _line_of_sight(self, cam: CameraTrack, fi: IntArray, target: FloatArray) -> BoolArray:
        rel = target - cam.centre[fi, :2]
        dist = np.hypot(rel[:, 0], rel[:, 1])
        hit, _ = self.map.first_hit("building", cam.centre[fi, :2],
                                    np.arctan2(rel[:, 1], rel[:, 0]), dist)
        clear: BoolArray = hit < 0
        return clear

    def persons(self, cam: CameraTrack, peds: Pedestrians, frames: IntArray) -> Sightings:
        """Pedestrians in view, in range and in sight; ``frames`` indexes ``peds``' frames."""
        cfg = self.cfg
        n_frames, n_p = len(frames), len(peds)
        fi = np.repeat(np.arange(n_frames), n_p)
        pi = np.tile(np.arange(n_p), n_frames)
        xy = peds.xy[pi, frames[fi]]
        foot = np.column_stack([xy, np.zeros(len(fi))])
        head = foot + np.array([0.0, 0.0, cfg.person_height_m])
        mid = cam.optical(0.5 * (foot + head), fi)
        dist = np.hypot(*(xy - cam.centre[fi, :2]).T)
        u, _ = pixels(cfg, mid)
        ok = peds.present[pi, frames[fi]] & (mid[:, 2] > 0.5) & (dist <= cfg.person_range_m) & \
            (u >= 0) & (u <= cfg.width_px)
        ok[ok] &= self._line_of_sight(cam, fi[ok], xy[ok])
        fi, pi, xy, mid, dist, u = fi[ok], pi[ok], xy[ok], mid[ok], dist[ok], u[ok]
        _, v_head = pixels(cfg, cam.optical(head[ok], fi))
        _, v_foot = pixels(cfg, cam.optical(foot[ok], fi))
        half = cfg.focal_px * cfg.person_width_m / 2.0 / mid[:, 2]
        raw = np.column_stack([u - half, v_head, u + half, v_foot])
        return self._boxed(PERSON, fi, pi, raw, mid, dist / cfg.person_range_m)

    def cars(self, cam: CameraTrack, cars: ParkedCars, corners: FloatArray) -> Sightings:
        """Parked cars in view, in range and in sight (the box of the projected 3D box)."""
        cfg = self.cfg
        if not len(cars):
            return Sightings.empty()
        d = np.hypot(cars.xy[None, :, 0] - cam.centre[:, None, 0],
                     cars.xy[None, :, 1] - cam.centre[:, None, 1])
        fi, ci = np.nonzero(d <= cfg.car_range_m)
        if not len(fi):
            return Sightings.empty()
        cen = np.column_stack([cars.xy[ci], np.full(len(ci), cfg.car_size_m[2] / 2.0)])
        mid = cam.optical(cen, fi)
        pc = cam.optical(corners[ci].reshape(-1, 3), np.repeat(fi, 8)).reshape(-1, 8, 3)
        u_mid, _ = pixels(cfg, mid)
        ok = (pc[:, :, 2].min(axis=1) > 0.3) & (u_mid >= 0) & (u_mid <= cfg.width_px)
        ok[ok] &= self._line_of_sight(cam, fi[ok], cars.xy[ci[ok]])
        fi, ci, mid, pc = fi[ok], ci[ok], mid[ok], pc[ok]
        u, v = pixels(cfg, pc)
        raw = np.column_stack([u.min(axis=1), v.min(axis=1), u.max(axis=1), v.max(axis=1)])
        return self._boxed(CAR, fi, ci, raw, mid, d[fi, ci] / cfg.car_range_m)

    def _boxed(self, kind: int, fi: IntArray, obj: IntArray, raw: FloatArray, mid: FloatArray,
               range_frac: FloatArray) -> Sightings:
        box = clip_boxes(self.cfg, raw)
        area = np.maximum((raw[:, 2] - raw[:, 0]) * (raw[:, 3] - raw[:, 1]), 1e-9)
        inside = (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])
        keep = (box[:, 2] - box[:, 0] >= 1.0) & (box[:, 3] - box[:, 1] >= 1.0)
        return Sightings(frame=fi[keep], kind=np.full(int(keep.sum()), kind), obj=obj[keep],
                         bbox=box[keep], depth_m=mid[keep, 2], range_frac=range_frac[keep],
                         hidden_frac=np.clip(1.0 - inside / area, 0.0, 1.0)[keep],
                         side=mid[keep, 0])


__all__ = [
    "BUILDING",
    "CAR",
    "CASCADE_M",
    "KIND_LABELS",
    "PATH",
    "PATH_BOX_PAD_PX",
    "PATH_SAMPLE_M",
    "PERSON",
    "TYPICAL_WIDTH_M",
    "CameraTrack",
    "Renderer",
    "Sightings",
]
