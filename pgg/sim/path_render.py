"""The path half of the simulator's renderer: ground samples along ways, path masks.

Every way is sampled once per map every :data:`PATH_SAMPLE_M` along its centre
line (an area way along its outline); a frame sees the samples in range, in the
image and in front of the building fan. A path detection is the box and depth of a
segmentation mask over the way's visible ground (``path_box="mask"``, masks leaking
onto touching ways) or a point on the way's surface (``"centroid"``).
:class:`PathRendering` holds this for :class:`pgg.sim.render.Renderer`, which
derives from it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import shapely

from pgg.osm.map import OsmMap
from pgg.sim.camera import CameraTrack, clip_boxes, pixels
from pgg.sim.config import ScenarioConfig
from pgg.sim.sightings import PATH, Sightings

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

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


def _wrap(angle: FloatArray) -> FloatArray:
    wrapped: FloatArray = (angle + np.pi) % (2.0 * np.pi) - np.pi
    return wrapped


class PathRendering:
    """The path sightings of :class:`pgg.sim.render.Renderer` (a base class of it).

    ``map``, ``cfg``, ``rel`` and ``step`` are the renderer's (its map, scenario and
    ray fan); :meth:`_sample_paths` sets the ``path_*`` attributes once per map.
    """

    map: OsmMap
    cfg: ScenarioConfig
    rel: FloatArray
    step: float
    path_pts: FloatArray
    path_feat: IntArray
    path_normal: FloatArray
    path_tree: shapely.STRtree
    path_width: FloatArray
    path_pairs: IntArray

    def _sample_paths(self, osm_map: OsmMap, cfg: ScenarioConfig) -> None:
        """Ground samples (every :data:`PATH_SAMPLE_M` m) of every way, their unit normals
        and tree, each way's width and the touching pairs of ways."""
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
        u, v = pixels(cfg, p)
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
            u_row, v_row = pixels(cfg, p_row)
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
        box = clip_boxes(cfg, np.column_stack([x0, y0, x1, y1]))
        # `row` and `starts` both follow the sorted group keys: one row per group.
        keep = (box[:, 2] - box[:, 0] >= 1.0) & (box[:, 3] - box[:, 1] >= 1.0)
        n = int(keep.sum())
        row = row[keep]
        return Sightings(frame=fi[row], kind=np.full(n, PATH), obj=feat[row], bbox=box[keep],
                         depth_m=z[row], range_frac=dist[row] / cfg.path_range_m,
                         hidden_frac=np.zeros(n), side=side[row])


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
