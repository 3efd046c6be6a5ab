"""Vectorized spatial queries over the edges of a feature set (ENU metres).

Every geometry is split once into its straight edges, stored as flat arrays
(edge start ``a`` (S, 2), direction ``d = b - a`` (S, 2), owning feature (S,)).
An STRtree over the edges finds the edges near each query; distances, ray hits
and bearings are then plain numpy over (query, edge) pairs, with no Python loop
per query. Point-in-polygon is GEOS's (an STRtree over the polygons).

Why edges rather than ``shapely.distance`` on (point, polygon) pairs: the
nearest point on a polygon is the nearest point on one of its edges, and the
numpy kernel over edge pairs is several times faster than one GEOS distance
plus one GEOS shortest-line call per pair.

The array primitives the queries use (ray fans, angle wrapping, orientation
signs, a geometry's chains) are in :mod:`pgg.osm.edge_ops`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import shapely

from pgg.osm.edge_ops import (
    FAN_MAX,
    FAN_STEP_RAD,
    coordinate_chains,
    fan_starts,
    first_min_per_run,
    side,
    wrap,
)

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
ObjArray = npt.NDArray[np.object_]

#: query points handled per batch, bounding the (query, edge) pair arrays' memory.
CHUNK = 16384
#: Largest rounding drift (rad) of angular_extent's running sum; beyond it a chain
#: passes through the origin.
_UNWRAP_TOL_RAD = 1e-6

#: Widening (rad) of an edge's angular span in :meth:`EdgeIndex._fan_rays`.
_FAN_SPAN_MARGIN_RAD = 1e-6
#: An edge end closer than this (m) to a fan's origin keeps all of its rays.
_FAN_NEAR_M = 1e-2


@dataclass(frozen=True)
class EdgeIndex:
    """Flat edge arrays of F geometries plus the trees that search them.

    Attributes:
        a: (S, 2) edge start points, ENU metres.
        b: (S, 2) edge end points, ENU metres (the tree's segments are ``a -> b``).
        d: (S, 2) edge vectors ``b - a``, metres.
        feature: int64 (S,) index of the owning feature.
        chain: int64 (S,) index of the owning ring/line (edges of one chain are
            contiguous and in order).
        outer: bool (S,) True for exterior rings and lines, False for holes.
        feat_start: int64 (F + 1,) CSR offsets: feature f owns edges
            ``feat_start[f]:feat_start[f + 1]`` (outer chains first).
        is_area: bool (F,) polygonal features (point-in-polygon applies).
    """

    a: FloatArray
    b: FloatArray
    d: FloatArray
    feature: IntArray
    chain: IntArray
    outer: BoolArray
    feat_start: IntArray
    is_area: BoolArray
    edge_tree: shapely.STRtree
    area_tree: shapely.STRtree
    area_ids: IntArray
    # derived in __post_init__: contiguous coordinate columns (gathers from them are
    # several times faster than from (S, 2) rows), the largest |coordinate| (m),
    # and the number of outer-ring edges per feature
    ax: FloatArray = field(init=False, repr=False)
    ay: FloatArray = field(init=False, repr=False)
    bx: FloatArray = field(init=False, repr=False)
    by: FloatArray = field(init=False, repr=False)
    abx: FloatArray = field(init=False, repr=False)
    aby: FloatArray = field(init=False, repr=False)
    extent: float = field(init=False, repr=False)
    outer_count: IntArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # a + d is not always b in float64: angular_extent uses a + d, as it always has
        ab = self.a + self.d
        for name, col in (("ax", self.a[:, 0]), ("ay", self.a[:, 1]), ("bx", self.b[:, 0]),
                          ("by", self.b[:, 1]), ("abx", ab[:, 0]), ("aby", ab[:, 1])):
            object.__setattr__(self, name, np.ascontiguousarray(col, dtype=np.float64))
        extent = float(max(np.abs(self.a).max(), np.abs(self.b).max())) if len(self.a) else 0.0
        object.__setattr__(self, "extent", extent)
        object.__setattr__(self, "outer_count", np.bincount(
            self.feature[self.outer], minlength=len(self.feat_start) - 1).astype(np.int64))

    @classmethod
    def build(cls, geoms: ObjArray) -> EdgeIndex:
        """Split ``geoms`` (F,) into edges and build the trees (once per map)."""
        starts, ends, feats, chains, outers = [], [], [], [], []
        counts = np.zeros(len(geoms), dtype=np.int64)
        n_chain = 0
        for f, geom in enumerate(geoms):
            rings = sorted(coordinate_chains(geom), key=lambda r: not r[1])
            for coords, is_outer in rings:
                if len(coords) < 2:
                    continue
                k = len(coords) - 1
                starts.append(coords[:-1])
                ends.append(coords[1:])
                feats.append(np.full(k, f, dtype=np.int64))
                chains.append(np.full(k, n_chain, dtype=np.int64))
                outers.append(np.full(k, is_outer, dtype=bool))
                counts[f] += k
                n_chain += 1
        if starts:
            a = np.ascontiguousarray(np.concatenate(starts), dtype=np.float64)
            b = np.ascontiguousarray(np.concatenate(ends), dtype=np.float64)
            feature, chain = np.concatenate(feats), np.concatenate(chains)
            outer = np.concatenate(outers)
        else:
            a = b = np.zeros((0, 2))
            feature = chain = np.zeros(0, dtype=np.int64)
            outer = np.zeros(0, dtype=bool)
        feat_start = np.zeros(len(geoms) + 1, dtype=np.int64)
        np.cumsum(counts, out=feat_start[1:])
        is_area = np.isin(shapely.get_type_id(np.asarray(geoms, dtype=object)), (3, 6))
        area_ids = np.flatnonzero(is_area).astype(np.int64)
        edge_geoms = shapely.linestrings(np.stack([a, b], axis=1)) if len(a) else \
            np.zeros(0, dtype=object)
        return cls(a=a, b=b, d=b - a, feature=feature, chain=chain, outer=outer,
                   feat_start=feat_start, is_area=is_area,
                   edge_tree=shapely.STRtree(edge_geoms),
                   area_tree=shapely.STRtree(np.asarray(geoms, dtype=object)[area_ids]),
                   area_ids=area_ids)

    # -- nearest points -------------------------------------------------------

    def nearest(self, points: FloatArray, radius: FloatArray,
                ) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
        """All features within ``radius`` of each point, with the nearest point.

        Args:
            points: (N, 2) ENU metres.
            radius: (N,) search radius per point, metres.

        Returns:
            ``(obs, feature, distance_m, offset)`` over M pairs, sorted by obs then
            distance; ``offset`` (M, 2) = nearest point minus query point (zero
            and distance 0 when the point lies inside a polygon).
        """
        parts = [self._nearest_chunk(points[i:i + CHUNK], radius[i:i + CHUNK], i)
                 for i in range(0, len(points), CHUNK)]
        if not parts:
            return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0),
                    np.zeros((0, 2)))
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]))

    def _nearest_chunk(self, pts: FloatArray, rad: FloatArray, base: int,
                       ) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
        boxes = shapely.box(pts[:, 0] - rad, pts[:, 1] - rad, pts[:, 0] + rad, pts[:, 1] + rad)
        qi, ei = self.edge_tree.query(boxes)
        # np.take of rows is several times faster than fancy indexing of (S, 2) arrays
        a, d = np.take(self.a, ei, axis=0), np.take(self.d, ei, axis=0)
        ap = np.take(pts, qi, axis=0) - a
        dd = np.einsum("ij,ij->i", d, d)
        t = np.einsum("ij,ij->i", ap, d) / np.maximum(dd, 1e-300)
        np.clip(t, 0.0, 1.0, out=t)
        off = d * t[:, None] - ap
        dist2 = np.einsum("ij,ij->i", off, off)
        keep = np.flatnonzero(dist2 <= rad[qi] ** 2)
        qi, fi = qi[keep], self.feature[ei[keep]]
        dist2, off = dist2[keep], np.take(off, keep, axis=0)
        # inside a polygon: distance 0 even when every edge is beyond the radius
        pq, pa = self.area_tree.query(shapely.points(pts), predicate="within")
        if len(pq):
            qi = np.concatenate([pq, qi])
            fi = np.concatenate([self.area_ids[pa], fi])
            dist2 = np.concatenate([np.zeros(len(pq)), dist2])
            off = np.concatenate([np.zeros((len(pq), 2)), off])
        # one row per (obs, feature): its nearest edge (argsort of an int key plus a
        # segmented min is ~10x faster than a lexsort here)
        n_feat = max(len(self.feat_start) - 1, 1)
        pair = qi.astype(np.int64) * n_feat + fi
        order = np.argsort(pair, kind="stable")
        ps, ds = pair[order], dist2[order]
        head = np.ones(len(ps), dtype=bool)
        head[1:] = ps[1:] != ps[:-1]
        starts = np.flatnonzero(head)
        gid = np.cumsum(head) - 1
        at_min = np.flatnonzero(ds == np.minimum.reduceat(ds, starts)[gid]) if len(ds) else \
            np.zeros(0, dtype=np.int64)
        g = gid[at_min]
        first = np.ones(len(g), dtype=bool)
        first[1:] = g[1:] != g[:-1]
        sel = order[at_min[first]]
        qi, fi, dist2, off = qi[sel], fi[sel], dist2[sel], off[sel]
        # rows are now grouped by obs; order each group by distance with one float key
        # (obs index + a fraction < 1 that grows with distance)
        frac = dist2 / (2.0 * float(dist2.max()) + 1.0) if len(dist2) else dist2
        order = np.argsort(qi + frac, kind="stable")
        return (qi[order].astype(np.int64) + base, fi[order], np.sqrt(dist2[order]),
                off[order])

    def covering(self, points: FloatArray) -> tuple[IntArray, IntArray]:
        """(point, feature) pairs of the polygonal features that cover each point.

        A point covered by a polygon lies inside it or on its boundary. The pairs
        are sorted by point, then feature.

        Args:
            points: (N, 2) ENU metres.

        Returns:
            ``(obs, feature)`` int64 (M,) each.
        """
        pq, pa = self.area_tree.query(shapely.points(points), predicate="intersects")
        obs, feature = pq.astype(np.int64), self.area_ids[pa]
        order = np.lexsort((feature, obs))
        return obs[order], feature[order]

    # -- rays --------------------------------------------------------------------

    def first_hit(self, origins: FloatArray, azimuth: FloatArray, max_range: FloatArray,
                  ) -> tuple[IntArray, FloatArray]:
        """First edge crossed by each ray ``origin + s * (cos az, sin az)``, 0 <= s <= max.

        Consecutive rays from one origin with slowly increasing azimuth (a fan, as
        a detection's visibility test casts) share one tree query; see :meth:`_crossing`.

        Returns:
            ``(feature (N,) int64, -1 when nothing is hit; range_m (N,), inf when
            nothing is hit)``.
        """
        n = len(origins)
        hit = np.full(n, -1, dtype=np.int64)
        rng = np.full(n, np.inf)
        if n == 0 or len(self.a) == 0:
            return hit, rng
        u = np.column_stack([np.cos(azimuth), np.sin(azimuth)])
        ends = origins + u * max_range[:, None]
        for lo in range(0, n, CHUNK):
            hi = min(lo + CHUNK, n)
            qi, ei = self._crossing(origins[lo:hi], ends[lo:hi],
                                    fan_starts(origins[lo:hi], azimuth[lo:hi]))
            if not len(qi):
                continue
            rows = lo + qi
            o, uu = np.take(origins, rows, axis=0), np.take(u, rows, axis=0)
            a, d = np.take(self.a, ei, axis=0), np.take(self.d, ei, axis=0)
            ao = a - o
            den = uu[:, 0] * d[:, 1] - uu[:, 1] * d[:, 0]
            s_num = ao[:, 0] * d[:, 1] - ao[:, 1] * d[:, 0]
            parallel = np.abs(den) < 1e-12 * np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-300)
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.where(parallel, 0.0, s_num / np.where(parallel, 1.0, den))
            # collinear overlap: the ray meets the nearer edge end (or starts on it)
            p_a = np.einsum("ij,ij->i", ao, uu)
            p_b = p_a + np.einsum("ij,ij->i", d, uu)
            s = np.where(parallel, np.maximum(np.minimum(p_a, p_b), 0.0), s)
            s = np.maximum(s, 0.0)
            # pairs come in (ray, tree traversal) order: ties in s go to the tree's first
            sel = first_min_per_run(qi, s)
            hit[lo + qi[sel]] = self.feature[ei[sel]]
            rng[lo + qi[sel]] = s[sel]
        return hit, rng

    def _crossing(self, origins: FloatArray, ends: FloatArray,
                  fan_starts: IntArray | None = None) -> tuple[IntArray, IntArray]:
        """(ray, edge) pairs whose closed segments intersect, as an STRtree 'intersects' query.

        Same pairs in the same order as ``edge_tree.query(rays, predicate="intersects")``
        (by ray, then in the tree's traversal order). Candidates come from one
        envelope query per fan (``fan_starts``: sorted first ray of each run of
        consecutive rays from one origin with increasing azimuth, spread < pi; default
        one ray per fan). Pairs with both edge ends more than ~1 um on the outer side
        of the fan's first or last ray, or on one side of their ray's line, are dropped
        (they cannot intersect); the rest must also pass the exact envelope test of
        their own ray, so they are a subset of the tree's envelope pairs. The
        orientation signs of the four endpoints then settle almost every pair in numpy
        (a GEOS predicate per pair costs ~10x more). A pair whose signs are not certain
        in float64 (touching, collinear, or within a rounding bound of either) is left
        to GEOS, so the result is GEOS's exactly.
        """
        n = len(origins)
        if n == 0 or len(self.a) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        if fan_starts is None:
            fan_starts = np.arange(n, dtype=np.int64)
        ox, oy = origins[:, 0].copy(), origins[:, 1].copy()
        ex, ey = ends[:, 0].copy(), ends[:, 1].copy()
        rx, ry = ex - ox, ey - oy
        # envelope of each fan: one tree query per fan instead of per ray
        x0, x1 = np.minimum(ox, ex), np.maximum(ox, ex)
        y0, y1 = np.minimum(oy, ey), np.maximum(oy, ey)
        boxes = shapely.box(np.minimum.reduceat(x0, fan_starts),
                            np.minimum.reduceat(y0, fan_starts),
                            np.maximum.reduceat(x1, fan_starts),
                            np.maximum.reduceat(y1, fan_starts))
        gi, ei = self.edge_tree.query(boxes)
        if not len(gi):
            return gi, ei
        # Conservative rejection margin of a cross product r x (x - o): ~1 um of
        # distance, far above its float64 rounding error at these coordinates.
        tol = (np.abs(rx) + np.abs(ry)) * (1e-6 + 1e-12 * (np.abs(ox) + np.abs(oy)
                                                           + self.extent))
        c = rx * oy - ry * ox  # r x o: r x (x - o) = rx * y - ry * x - c
        fan_end = np.append(fan_starts[1:], n) - 1
        fan_n = fan_end - fan_starts + 1
        if len(gi) and np.any(fan_n > 1):
            # both edge ends right of the fan's first ray, or left of its last one
            axe, aye, bxe, bye = self.ax[ei], self.ay[ei], self.bx[ei], self.by[ei]
            f, g = fan_starts[gi], fan_end[gi]
            rxf, ryf, cf, tf = rx[f], ry[f], c[f], tol[f]
            out = ((rxf * aye - ryf * axe - cf < -tf) & (rxf * bye - ryf * bxe - cf < -tf))
            rxl, ryl, cl, tl = rx[g], ry[g], c[g], tol[g]
            out |= ((rxl * aye - ryl * axe - cl > tl) & (rxl * bye - ryl * bxe - cl > tl))
            keep_g = np.flatnonzero(~out)
            gi, ei = gi[keep_g], ei[keep_g]
            qi, ei = self._fan_rays(ox, oy, rx, ry, fan_starts, fan_n, gi, ei)
        else:
            qi = fan_starts[gi]
        ax, ay, bx, by = self.ax[ei], self.ay[ei], self.bx[ei], self.by[ei]
        # both edge ends clearly on one side of the ray's line: no intersection
        rxq, ryq, cq, tq = rx[qi], ry[qi], c[qi], tol[qi]
        ca = rxq * ay - ryq * ax - cq
        cb = rxq * by - ryq * bx - cq
        near = np.flatnonzero(~(((ca > tq) & (cb > tq)) | ((ca < -tq) & (cb < -tq))))
        qi, ei = qi[near], ei[near]
        ax, ay, bx, by = ax[near], ay[near], bx[near], by[near]
        # the exact envelope test of the ray itself (a subset of the tree's pairs)
        env = np.flatnonzero((np.minimum(ax, bx) <= x1[qi]) & (np.maximum(ax, bx) >= x0[qi])
                             & (np.minimum(ay, by) <= y1[qi]) & (np.maximum(ay, by) >= y0[qi]))
        qi, ei = qi[env], ei[env]
        ax, ay, bx, by = ax[env], ay[env], bx[env], by[env]
        px, py = ox[qi], oy[qi]
        rxq, ryq = rx[qi], ry[qi]
        # sides of the edge's end points relative to the ray's line
        s_ab = side(rxq, ryq, ax - px, ay - py) * side(rxq, ryq, bx - px, by - py)
        open_ = np.flatnonzero(s_ab != 1)  # 1: both strictly on one side, certainly apart
        qi, ei, s_ab = qi[open_], ei[open_], s_ab[open_]
        px, py, ax, ay = px[open_], py[open_], ax[open_], ay[open_]
        qx, qy = ex[qi], ey[qi]  # not px + rx: that is rounded
        # sides of the ray's end points relative to the edge's line
        dx, dy = bx[open_] - ax, by[open_] - ay
        s_pe = side(dx, dy, px - ax, py - ay) * side(dx, dy, qx - ax, qy - ay)
        keep = (s_ab == -1) & (s_pe == -1)  # proper crossing, certainly intersects
        unsure = np.flatnonzero((s_pe != 1) & ~keep)
        if len(unsure):
            # prepared, as the tree's predicate query (GEOS treats a zero-length
            # line differently in the prepared and the plain predicate)
            uq = qi[unsure]
            ray_geoms = shapely.linestrings(np.stack([origins[uq], ends[uq]], axis=1))
            shapely.prepare(ray_geoms)
            keep[unsure] = shapely.intersects(ray_geoms, self.edge_tree.geometries[ei[unsure]])
        return qi[keep], ei[keep]

    def _fan_rays(self, ox: FloatArray, oy: FloatArray, rx: FloatArray, ry: FloatArray,
                  fan_starts: IntArray, fan_n: IntArray, gi: IntArray, ei: IntArray,
                  ) -> tuple[IntArray, IntArray]:
        """(ray, edge) pairs of the (fan ``gi``, edge ``ei``) pairs whose edge may meet the ray.

        An edge meets a ray only if the ray's direction ``(rx, ry)`` lies in the
        edge's angular span seen from the fan's origin (the span of a segment not
        through the origin is under pi). The span is widened by
        :data:`_FAN_SPAN_MARGIN_RAD`, far above the rounding of the bearings, and an
        edge with an end within :data:`_FAN_NEAR_M` of the origin or a span near pi
        keeps every ray: the pairs kept are a superset of the intersecting ones, the
        exact tests that follow decide. Ray-major, each ray's edges in the order of
        ``ei`` (the tree's), as pairing every ray of a fan with every edge of it.
        """
        f = fan_starts[gi]
        ex_a, ey_a = self.ax[ei] - ox[f], self.ay[ei] - oy[f]
        ex_b, ey_b = self.bx[ei] - ox[f], self.by[ei] - oy[f]
        th_a = np.arctan2(ey_a, ex_a)
        width = wrap(np.arctan2(ey_b, ex_b) - th_a)
        ray_th = np.arctan2(ry, rx)
        start = wrap(th_a - ray_th[f])  # the span relative to the fan's first ray
        lo = start + np.minimum(width, 0.0) - _FAN_SPAN_MARGIN_RAD
        hi = start + np.maximum(width, 0.0) + _FAN_SPAN_MARGIN_RAD
        every = ((np.abs(width) > np.pi - 0.05)
                 | (np.minimum(np.hypot(ex_a, ey_a), np.hypot(ex_b, ey_b)) < _FAN_NEAR_M))
        # every (pair, j-th ray of its fan) at once, (G, J) with J <= FAN_MAX: a few
        # hundred pairs a window, where a loop over j paid numpy's per-call cost
        # J times per step; the tests are elementwise, so the same bits
        j = np.arange(int(fan_n.max()) if len(gi) else 0)
        ray = np.minimum(f[:, None] + j, len(rx) - 1)
        rho = wrap((ray_th[ray] - ray_th[f][:, None]).ravel()).reshape(ray.shape)  # wrap: 1-D
        lo, hi = lo[:, None], hi[:, None]
        meets = every[:, None] | (((rho >= lo) & (rho <= hi))
                                  | ((rho + 2.0 * np.pi >= lo) & (rho + 2.0 * np.pi <= hi))
                                  | ((rho - 2.0 * np.pi >= lo) & (rho - 2.0 * np.pi <= hi)))
        pair_all, j_of = np.nonzero(meets & (fan_n[gi][:, None] > j))
        ray_all = ray[pair_all, j_of]
        # a pair's rays differ, so the keys are unique: ray-major, pairs in order
        order = np.argsort(ray_all * max(len(gi), 1) + pair_all, kind="stable")
        return ray_all[order].astype(np.int64, copy=False), ei[pair_all[order]]

    # -- bearings ----------------------------------------------------------------

    def angular_extent(self, feature: IntArray, origins: FloatArray,
                       ) -> tuple[FloatArray, FloatArray]:
        """Bearing interval (rad, CCW from East) of each feature seen from its origin.

        Bearings are unwrapped along each outer ring so that non-convex footprints
        (a U around the origin) are exact; the interval is ``[az_min, az_max]``
        with ``az_max - az_min <= 2 pi``, and the full circle when the origin lies
        inside an outer ring. Holes do not narrow the interval.
        """
        m = len(feature)
        az_min, az_max = np.full(m, np.nan), np.full(m, np.nan)
        counts = self.outer_count[feature]
        valid = counts > 0
        if not np.any(valid):
            return az_min, az_max
        pairs = np.flatnonzero(valid)
        counts = counts[pairs]
        starts = np.zeros(len(pairs), dtype=np.int64)
        np.cumsum(counts[:-1], out=starts[1:])
        n_rows = int(counts.sum())
        pair_of = np.repeat(np.arange(len(pairs)), counts)
        # each pair's outer edges are the contiguous run feat_start[f]:+count
        edge = np.arange(n_rows) + np.repeat(self.feat_start[feature[pairs]] - starts, counts)
        ox, oy = np.repeat(origins[pairs, 0], counts), np.repeat(origins[pairs, 1], counts)
        th_a = np.arctan2(self.ay[edge] - oy, self.ax[edge] - ox)
        th_b = np.arctan2(self.aby[edge] - oy, self.abx[edge] - ox)
        delta = wrap(th_b - th_a)
        chain = self.chain[edge]
        block = np.ones(n_rows, dtype=bool)
        block[1:] = (chain[1:] != chain[:-1]) | (pair_of[1:] != pair_of[:-1])
        block_start = np.flatnonzero(block)
        block_id = np.cumsum(block) - 1
        # per chain (block): its first bearing unwrapped next to the feature's first
        # vertex's, and the running sum of delta before it
        ref = th_a[starts][pair_of[block_start]]  # bearing of the feature's first vertex
        th0 = (ref + wrap(th_a[block_start] - ref))[block_id]
        csum = np.cumsum(delta)
        before = (csum[block_start] - delta[block_start])[block_id]
        # The running sum locates each edge end to within rounding, a drift that
        # depends on everything summed before it in the arrays; the end's own
        # bearing plus the whole turns the sum says is exact and the same whatever
        # else is asked. Where a chain runs through the origin itself (a bearing
        # of a zero vector) the sum is no whole number of turns off: it is kept.
        summed = th0 + (csum - before)
        turns = np.rint((summed - th_b) / (2.0 * np.pi))
        snapped = th_b + 2.0 * np.pi * turns
        th_end = np.where(np.abs(snapped - summed) < _UNWRAP_TOL_RAD, snapped, summed)
        lo = np.minimum.reduceat(np.minimum(th_end, th0), starts)
        hi = np.maximum.reduceat(np.maximum(th_end, th0), starts)
        winding = np.add.reduceat(delta, block_start)
        closed = np.abs(winding) > np.pi
        inside = np.zeros(len(pairs), dtype=bool)
        inside[pair_of[block_start][closed]] = True
        ref_p = th_a[starts]
        lo[inside], hi[inside] = ref_p[inside] - np.pi, ref_p[inside] + np.pi
        hi = np.minimum(hi, lo + 2.0 * np.pi)
        az_min[pairs], az_max[pairs] = lo, hi
        return az_min, az_max


__all__ = ["CHUNK", "FAN_MAX", "FAN_STEP_RAD", "EdgeIndex"]
