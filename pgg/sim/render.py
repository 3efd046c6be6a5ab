"""What the camera really sees in one window: true sightings as parallel arrays.

A sighting is one (frame, object) pair that is in the field of view, in range
and not hidden behind a building, with its exact image box and optical-frame
depth. Everything is vectorized over the window's frames: one ``first_hit``
call casts the whole ray fan of every frame, one more checks the line of sight
to every pedestrian and car candidate.

Frames: ENU world (metres, z up from the ground plane), REP-103 body, optical
camera (x right, y down, z forward); pixels (u right, v down).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely

from pgg.osm.map import OsmMap
from pgg.sim.actors import ParkedCars, Pedestrians
from pgg.sim.config import ScenarioConfig

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

BUILDING, PATH, PERSON, CAR = 0, 1, 2, 3
KIND_LABELS = ("building", "path", "person", "car")
CASCADE_M = (25.0, 75.0)
"""Stage ends of the ray cast (see :meth:`Renderer._cascade`), metres."""
PATH_SAMPLE_M = 1.0
"""Spacing of the ground points sampled along each path, metres."""
#: Typical carriageway/way width by highway type (m), for ways without a width tag:
#: two lanes of ~3-3.5 m for roads, less for minor ways (European street design).
TYPICAL_WIDTH_M = {
    "motorway": 11.0, "trunk": 10.0, "primary": 9.0, "secondary": 8.0, "tertiary": 7.0,
    "unclassified": 6.0, "residential": 6.0, "living_street": 5.0, "service": 4.0,
    "pedestrian": 6.0, "track": 3.0, "footway": 2.0, "cycleway": 2.0, "path": 1.5,
    "steps": 2.0, "bridleway": 2.0, "platform": 3.0,
}
PATH_BOX_PAD_PX = 4.0
"""Vertical padding of a path mask's box beyond its extreme ground samples, pixels."""


@dataclass(frozen=True)
class Sightings:
    """M true sightings of one window (parallel arrays).

    Attributes:
        frame: int64 (M,) frame index within the window.
        kind: int64 (M,) BUILDING, PATH, PERSON or CAR.
        obj: int64 (M,) feature index (buildings, paths), person or car index.
        bbox: (M, 4) exact box x0, y0, x1, y1, pixels, inside the image.
        depth_m: (M,) optical-frame z of the object point at the box centre, metres.
        range_frac: (M,) horizontal range / the label's maximum range.
        hidden_frac: (M,) fraction of the object occluded or cut off by the image edge.
        side: (M,) optical x of the object point (> 0: right of the camera), metres.
    """

    frame: IntArray
    kind: IntArray
    obj: IntArray
    bbox: FloatArray
    depth_m: FloatArray
    range_frac: FloatArray
    hidden_frac: FloatArray
    side: FloatArray

    def __len__(self) -> int:
        return len(self.frame)

    @classmethod
    def concat(cls, parts: list[Sightings]) -> Sightings:
        """One batch from several, ordered by frame (stable within a frame)."""
        cat = {name: np.concatenate([getattr(p, name) for p in parts])
               for name in cls.__dataclass_fields__}
        order = np.argsort(cat["frame"], kind="stable")
        return cls(**{k: v[order] for k, v in cat.items()})

    @classmethod
    def empty(cls) -> Sightings:
        """No sightings."""
        i, f = np.zeros(0, np.int64), np.zeros(0)
        return cls(i, i, i, np.zeros((0, 4)), f, f, f, f)


@dataclass(frozen=True)
class CameraTrack:
    """The true camera of each frame of a window.

    Attributes:
        centre: (F, 3) optical centre, ENU metres.
        world_from_camera: (F, 3, 3) optical -> ENU rotation.
        axis_az: (F,) azimuth of the optical axis, rad CCW from East.
        way: int64 (F,) path feature index under the robot.
    """

    centre: FloatArray
    world_from_camera: FloatArray
    axis_az: FloatArray
    way: IntArray

    @classmethod
    def from_body(cls, cfg: ScenarioConfig, xy: FloatArray, yaw: FloatArray,
                  way: IntArray) -> CameraTrack:
        """From body positions (F, 2) ENU metres on the ground and yaws (F,) rad."""
        c, s = np.cos(yaw), np.sin(yaw)
        r_wb = np.zeros((len(yaw), 3, 3))
        r_wb[:, 0, 0], r_wb[:, 0, 1], r_wb[:, 1, 0], r_wb[:, 1, 1] = c, -s, s, c
        r_wb[:, 2, 2] = 1.0
        r_wc = r_wb @ cfg.body_from_camera_rotation
        centre = np.column_stack([xy, np.zeros(len(yaw))]) + r_wb @ np.asarray(
            cfg.camera_translation_m)
        axis = r_wc[:, :, 2]
        return cls(centre=centre, world_from_camera=r_wc,
                   axis_az=np.arctan2(axis[:, 1], axis[:, 0]), way=way)

    def optical(self, points: FloatArray, frame: IntArray) -> FloatArray:
        """ENU points (M, 3) seen from the camera of ``frame`` (M,) -> optical (M, 3)."""
        rel = points - self.centre[frame]
        result: FloatArray = np.einsum("mji,mj->mi", self.world_from_camera[frame], rel)
        return result


def _pixels(cfg: ScenarioConfig, p: FloatArray) -> tuple[FloatArray, FloatArray]:
    f = cfg.focal_px
    z = np.maximum(p[..., 2], 1e-6)
    return cfg.width_px / 2.0 + f * p[..., 0] / z, cfg.height_px / 2.0 + f * p[..., 1] / z


def _wrap(angle: FloatArray) -> FloatArray:
    wrapped: FloatArray = (angle + np.pi) % (2.0 * np.pi) - np.pi
    return wrapped


def _groups(key: IntArray) -> tuple[IntArray, IntArray, IntArray]:
    """Sort order, group starts (into the sorted order) and group id of each sorted row."""
    order = np.argsort(key, kind="stable")
    ks = key[order]
    head = np.ones(len(ks), dtype=bool)
    head[1:] = ks[1:] != ks[:-1]
    return order, np.flatnonzero(head), np.cumsum(head) - 1


class Renderer:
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
        pts, feats = [], []
        for f, geom in enumerate(osm_map.paths.geoms):
            line = geom.exterior if shapely.get_type_id(geom) == 3 else geom
            n = max(int(np.ceil(line.length / PATH_SAMPLE_M)), 1)
            pts.append(shapely.get_coordinates(
                shapely.line_interpolate_point(line, np.linspace(0.0, line.length, n + 1))))
            feats.append(np.full(n + 1, f, dtype=np.int64))
        self.path_pts = np.concatenate(pts) if pts else np.zeros((0, 2))
        self.path_feat = np.concatenate(feats) if feats else np.zeros(0, np.int64)
        # unit normal of the way at each sample (central differences within a way)
        tangent = np.zeros_like(self.path_pts)
        if len(self.path_pts) > 1:
            same_next = np.r_[self.path_feat[1:] == self.path_feat[:-1], False]
            same_prev = np.r_[False, self.path_feat[1:] == self.path_feat[:-1]]
            nxt = np.where(same_next[:, None], np.roll(self.path_pts, -1, axis=0), self.path_pts)
            prv = np.where(same_prev[:, None], np.roll(self.path_pts, 1, axis=0), self.path_pts)
            tangent = nxt - prv
        norm = np.maximum(np.hypot(tangent[:, 0], tangent[:, 1]), 1e-9)
        self.path_normal = np.column_stack([-tangent[:, 1] / norm, tangent[:, 0] / norm])
        self.path_tree = shapely.STRtree(shapely.points(self.path_pts))
        w = osm_map.paths.width_m
        typical = np.array([TYPICAL_WIDTH_M.get(u, cfg.default_path_width_m)
                            for u in osm_map.paths.usage])
        self.path_width = np.where(np.isfinite(w) & (w > 0), w, typical)
        self.path_pairs = self._touching_paths()

    def _touching_paths(self) -> IntArray:
        """(K, 2) pairs i < j of ways whose surfaces (centre line buffered by half the
        width; an area way's polygon) lie within ``path_spill_gap_m``: a sidewalk beside
        its road, the next way of the same street at a junction."""
        paths = self.map.paths
        if len(paths) < 2 or self.cfg.path_spill_prob <= 0.0:
            return np.zeros((0, 2), dtype=np.int64)
        surface = np.where(paths.is_area, paths.geoms,
                           shapely.buffer(paths.geoms, self.path_width / 2.0, cap_style="flat"))
        a, b = shapely.STRtree(surface).query(surface, predicate="dwithin",
                                              distance=self.cfg.path_spill_gap_m)
        pairs: IntArray = np.column_stack([a, b])[a < b].astype(np.int64)
        return pairs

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
        u, v_bottom = _pixels(cfg, pg)
        _, v_top = _pixels(cfg, pr)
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
        box = _clip(cfg, box)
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

    # -- paths -------------------------------------------------------------------

    def paths(self, cam: CameraTrack, fan_rng: FloatArray, rng: np.random.Generator,
              ) -> tuple[Sightings, list[set[int]]]:
        """One detection per path seen on the ground, and the visible paths per frame.

        The detection's point is where a segmentation mask's centroid lands: on the
        way's surface, anywhere across its width (``path_lateral_frac``), not on
        the OSM centre line.
        """
        cfg = self.cfg
        n_frames = len(cam.axis_az)
        lo, hi = cam.centre[:, :2].min(axis=0), cam.centre[:, :2].max(axis=0)
        near = self.path_tree.query(shapely.box(*(lo - cfg.path_range_m),
                                                *(hi + cfg.path_range_m)))
        visible: list[set[int]] = [set() for _ in range(n_frames)]
        if not len(near):
            return Sightings.empty(), visible
        fi = np.repeat(np.arange(n_frames), len(near))
        si = np.tile(near, n_frames)
        pts = np.column_stack([self.path_pts[si], np.zeros(len(si))])
        p = cam.optical(pts, fi)
        u, v = _pixels(cfg, p)
        rel = self.path_pts[si] - cam.centre[fi, :2]
        dist = np.hypot(rel[:, 0], rel[:, 1])
        ok = (dist <= cfg.path_range_m) & (p[:, 2] > 0.5) & (u >= 0) & (u <= cfg.width_px) & \
            (v >= 0) & (v <= cfg.height_px)
        ray = np.round((self.rel[0] - _wrap(np.arctan2(rel[:, 1], rel[:, 0])
                                            - cam.axis_az[fi])) / self.step).astype(np.int64)
        in_fan = (ray >= 0) & (ray < len(self.rel))
        ok &= in_fan
        ok[ok] &= dist[ok] < fan_rng[fi[ok], ray[ok]]
        fi, si, p, u, v, dist = fi[ok], si[ok], p[ok], u[ok], v[ok], dist[ok]
        feat = self.path_feat[si]
        # A stub of a way (a side street glimpsed at a junction) is no path in view:
        # keep ways with at least min_path_visible_m of ground samples in the frame.
        group = fi * len(self.path_width) + feat
        _, inverse, counts = np.unique(group, return_inverse=True, return_counts=True)
        long_enough = counts[inverse] * PATH_SAMPLE_M >= cfg.min_path_visible_m
        fi, si, p, u, v, dist = (a[long_enough] for a in (fi, si, p, u, v, dist))
        feat = feat[long_enough]
        for f, g in set(zip(fi.tolist(), feat.tolist(), strict=True)):
            visible[f].add(g)
        if not len(fi):
            return Sightings.empty(), visible
        z = p[:, 2]
        group = fi * len(self.path_width) + feat
        if cfg.path_box == "mask":
            i, way, group = self._spill_masks(fi, feat, rng)
            # An area way's samples lie on its outline, the edge of its ground: they
            # bound its mask but widen it by nothing (its ground is inside the polygon),
            # each standing for the 1 m of ground just inside the edge.
            area = self.map.paths.is_area[feat[i]]
            across = np.where(area, 0.0, self.path_width[feat[i]])
            ground = np.where(area, PATH_SAMPLE_M, across) * PATH_SAMPLE_M
            return self._mask_boxes(fi[i], way, group, across, ground, u[i], v[i], z[i],
                                    dist[i], p[i, 0]), visible
        ahead = np.where(feat == cam.way[fi], cfg.own_path_ahead_m, cfg.path_ahead_m)
        # A mask's centroid: the pixel-area-weighted median (area ~ 1 / z^2) of the
        # way's visible ground samples beyond `ahead` (all samples if none is).
        row = _weighted_median_rows(group, z, np.where(z >= ahead, 1.0 / np.maximum(z, 0.5) ** 2,
                                                       0.0))
        if cfg.path_lateral_frac > 0.0 and len(row):
            offset = rng.uniform(-1.0, 1.0, len(row)) * cfg.path_lateral_frac * 0.5 \
                * self.path_width[feat[row]]
            # An area way is sampled on its outline: move its point inside the polygon.
            area = self.map.paths.is_area[feat[row]]
            if area.any():
                depth_in = rng.uniform(*cfg.area_inset_m, int(area.sum()))
                base = self.path_pts[si[row]][area]
                normal = self.path_normal[si[row]][area]
                geoms = self.map.paths.geoms[feat[row]][area]
                plus = shapely.contains_xy(geoms, *(base + normal * depth_in[:, None]).T)
                offset[area] = np.where(plus, depth_in, -depth_in)
            ground = self.path_pts[si[row]] + self.path_normal[si[row]] * offset[:, None]
            p_row = cam.optical(np.column_stack([ground, np.zeros(len(row))]), fi[row])
            u_row, v_row = _pixels(cfg, p_row)
            fine = (p_row[:, 2] > 0.5) & (u_row >= 0) & (u_row <= cfg.width_px) & \
                (v_row >= 0) & (v_row <= cfg.height_px)
            u[row] = np.where(fine, u_row, u[row])
            v[row] = np.where(fine, v_row, v[row])
            z[row] = np.where(fine, p_row[:, 2], z[row])
        f = cfg.focal_px
        uc, vc, zc = u[row], v[row], z[row]
        half_w = np.maximum(f * self.path_width[feat[row]] / 2.0 / zc, 8.0)
        half_h = np.maximum(0.3 * (vc - cfg.height_px / 2.0), 4.0)
        half_w = np.minimum(half_w, np.minimum(uc, cfg.width_px - uc))
        half_h = np.minimum(half_h, np.minimum(vc, cfg.height_px - vc))
        box = np.column_stack([uc - half_w, vc - half_h, uc + half_w, vc + half_h])
        keep = (half_w >= 1.0) & (half_h >= 1.0)
        n = int(keep.sum())
        return Sightings(frame=fi[row][keep], kind=np.full(n, PATH), obj=feat[row][keep],
                         bbox=box[keep], depth_m=zc[keep],
                         range_frac=dist[row][keep] / cfg.path_range_m,
                         hidden_frac=np.zeros(n), side=p[row, 0][keep]), visible

    def _spill_masks(self, fi: IntArray, feat: IntArray, rng: np.random.Generator,
                     ) -> tuple[IntArray, IntArray, IntArray]:
        """The ground samples under each way's mask: (sample index (M,), label (M,), group (M,)).

        A segmenter prompted for "path" sees paved ground, not OSM ways: the mask of
        a sidewalk leaks over the kerb onto the road beside it, and the road's mask
        onto the sidewalk; the mask of the way ahead runs on into the next way of the
        same street past a junction. Each touching pair (:meth:`_touching_paths`) with
        both ways in view leaks for the whole window with probability
        ``path_spill_prob`` (the scene's look, not a per-frame coin); leaking pairs
        chain into components, and every way of a component, in each frame it is in
        view, gets one detection whose mask is the whole component's visible ground.
        Each way keeps its own detection (the detector finds it; the box is wrong),
        so this costs association, not detection.

        Args:
            fi, feat: (N,) frame and way of each visible ground sample.
        """
        n = len(self.path_width)
        label = np.arange(n, dtype=np.int64)
        pairs = self.path_pairs
        if len(pairs) and self.cfg.path_spill_prob > 0.0:
            here = np.zeros(n, dtype=bool)
            here[feat] = True
            pairs = pairs[here[pairs[:, 0]] & here[pairs[:, 1]]]
            pairs = pairs[rng.random(len(pairs)) < self.cfg.path_spill_prob]
            for _ in range(len(pairs)):  # label propagation: components of leaking pairs
                low = np.minimum(label[pairs[:, 0]], label[pairs[:, 1]])
                if np.array_equal(low, label[pairs[:, 0]]) and \
                        np.array_equal(low, label[pairs[:, 1]]):
                    break
                np.minimum.at(label, pairs[:, 0], low)
                np.minimum.at(label, pairs[:, 1], low)
        comp_key = fi * n + label[feat]  # (frame, component) of each sample
        members = np.unique(fi * n + feat)  # (frame, way) pairs in view: one mask each
        member_comp = (members // n) * n + label[members % n]
        order = np.argsort(comp_key, kind="stable")
        lo = np.searchsorted(comp_key[order], member_comp, side="left")
        hi = np.searchsorted(comp_key[order], member_comp, side="right")
        count = hi - lo
        # for each member, the run order[lo:hi] of its component's samples
        offset = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        sample = order[np.repeat(lo, count) + offset]
        way = np.repeat(members % n, count)
        group = np.repeat(members, count)
        return sample, way, group

    def _mask_boxes(self, fi: IntArray, feat: IntArray, group: IntArray, width: FloatArray,
                    ground_m2: FloatArray, u: FloatArray, v: FloatArray, z: FloatArray,
                    dist: FloatArray, side: FloatArray) -> Sightings:
        """Path detections as a segmenter reports them: the box of the way's visible
        ground and the median depth under its mask.

        Each ground sample standing for ``A`` m^2 of ground (a 1 m stretch of a way
        of width ``w``: ``A = w``) covers ~``f^2 A h / z^3`` pixels (h: camera
        height; foreshortening), so the mask's median depth is the
        ``A / z^3``-weighted median of the samples' z: near ground dominates.
        The box spans the samples' pixels widened by the ground's half width
        across ``f w / 2z`` (0 on an area way's outline: its edge). pgg (like the
        paper) grounds the box *centre* at that depth,
        so a way seen obliquely, curving or cut off by the image edge is grounded
        off its surface, towards the image centre: the systematic error of real
        path masks, which no number of frames averages away.

        Args: parallel (N,) arrays of the visible samples: frame, the mask's label
        (feature index), the mask's group key (one per frame and mask), the width (m)
        and area (``ground_m2``, m^2) of the ground the sample stands for, pixels u,
        v, optical z (m), horizontal range (m), optical x (m).
        """
        cfg, f = self.cfg, self.cfg.focal_px
        row = _weighted_median_rows(group, z, ground_m2 / np.maximum(z, 0.5) ** 3)
        half = f * width / 2.0 / np.maximum(z, 0.5)
        order = np.argsort(group, kind="stable")
        g = group[order]
        starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
        x0 = np.minimum.reduceat((u - half)[order], starts)
        x1 = np.maximum.reduceat((u + half)[order], starts)
        y0 = np.minimum.reduceat(v[order], starts) - PATH_BOX_PAD_PX
        y1 = np.maximum.reduceat(v[order], starts) + PATH_BOX_PAD_PX
        box = _clip(cfg, np.column_stack([x0, y0, x1, y1]))
        # `row` and `starts` both follow the sorted group keys: one row per group.
        keep = (box[:, 2] - box[:, 0] >= 1.0) & (box[:, 3] - box[:, 1] >= 1.0)
        n = int(keep.sum())
        row = row[keep]
        return Sightings(frame=fi[row], kind=np.full(n, PATH), obj=feat[row], bbox=box[keep],
                         depth_m=z[row], range_frac=dist[row] / cfg.path_range_m,
                         hidden_frac=np.zeros(n), side=side[row])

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
        u, _ = _pixels(cfg, mid)
        ok = peds.present[pi, frames[fi]] & (mid[:, 2] > 0.5) & (dist <= cfg.person_range_m) & \
            (u >= 0) & (u <= cfg.width_px)
        ok[ok] &= self._line_of_sight(cam, fi[ok], xy[ok])
        fi, pi, xy, mid, dist, u = fi[ok], pi[ok], xy[ok], mid[ok], dist[ok], u[ok]
        _, v_head = _pixels(cfg, cam.optical(head[ok], fi))
        _, v_foot = _pixels(cfg, cam.optical(foot[ok], fi))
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
        u_mid, _ = _pixels(cfg, mid)
        ok = (pc[:, :, 2].min(axis=1) > 0.3) & (u_mid >= 0) & (u_mid <= cfg.width_px)
        ok[ok] &= self._line_of_sight(cam, fi[ok], cars.xy[ci[ok]])
        fi, ci, mid, pc = fi[ok], ci[ok], mid[ok], pc[ok]
        u, v = _pixels(cfg, pc)
        raw = np.column_stack([u.min(axis=1), v.min(axis=1), u.max(axis=1), v.max(axis=1)])
        return self._boxed(CAR, fi, ci, raw, mid, d[fi, ci] / cfg.car_range_m)

    def _boxed(self, kind: int, fi: IntArray, obj: IntArray, raw: FloatArray, mid: FloatArray,
               range_frac: FloatArray) -> Sightings:
        box = _clip(self.cfg, raw)
        area = np.maximum((raw[:, 2] - raw[:, 0]) * (raw[:, 3] - raw[:, 1]), 1e-9)
        inside = (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])
        keep = (box[:, 2] - box[:, 0] >= 1.0) & (box[:, 3] - box[:, 1] >= 1.0)
        return Sightings(frame=fi[keep], kind=np.full(int(keep.sum()), kind), obj=obj[keep],
                         bbox=box[keep], depth_m=mid[keep, 2], range_frac=range_frac[keep],
                         hidden_frac=np.clip(1.0 - inside / area, 0.0, 1.0)[keep],
                         side=mid[keep, 0])


def _weighted_median_rows(group: IntArray, z: FloatArray, weight: FloatArray) -> IntArray:
    """Per group, the row whose ``z`` is the ``weight``-weighted median (rows of all-zero
    weight groups count equally); rows in order of the sorted group keys."""
    order = np.lexsort((z, group))
    g = group[order]
    start = np.ones(len(order), dtype=bool)
    start[1:] = g[1:] != g[:-1]
    gid = np.cumsum(start) - 1
    w = weight[order]
    total = np.bincount(gid, weights=w)
    w = np.where(total[gid] > 0.0, w, 1.0)
    total = np.bincount(gid, weights=w)
    cum = np.cumsum(w)
    before = np.r_[0.0, cum][np.flatnonzero(start)][gid]
    past_half = (cum - before) >= 0.5 * total[gid]
    first_past = past_half & ~np.r_[False, past_half[:-1] & ~start[1:]]
    rows: IntArray = order[first_past]
    return rows


def _clip(cfg: ScenarioConfig, box: FloatArray) -> FloatArray:
    out = box.copy()
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, float(cfg.width_px))
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, float(cfg.height_px))
    return out
