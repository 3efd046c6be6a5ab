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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
ObjArray = npt.NDArray[np.object_]

#: query points handled per batch, bounding the (query, edge) pair arrays' memory.
CHUNK = 16384


def _wrap(angle: FloatArray) -> FloatArray:
    """Wrap radians into [-pi, pi)."""
    wrapped: FloatArray = (angle + np.pi) % (2.0 * np.pi) - np.pi
    return wrapped


#: Relative rounding bound of :func:`_side`'s determinant (the exact bound is
#: ~3.3e-16 of ``|left| + |right|``; this leaves a wide margin).
_ORIENT_REL_ERR = 1e-12


def _side(dx: FloatArray, dy: FloatArray, rx: FloatArray, ry: FloatArray) -> IntArray:
    """Sign of the cross product ``d x r`` per element: +1 (r left of d), -1, or 0 when unsure.

    ``d = q - p`` and ``r = t - p`` give the turn p -> q -> t. 0 covers collinear points
    and any determinant within the float64 rounding bound, so a non-zero sign is exact.
    """
    left = dx * ry
    right = dy * rx
    det = left - right
    bound = _ORIENT_REL_ERR * (np.abs(left) + np.abs(right))
    out: IntArray = (det > bound).astype(np.int64) - (det < -bound)
    return out


def _rings(geom: object) -> list[tuple[FloatArray, bool]]:
    """Coordinate chains of a geometry: (coords (K, 2), is_exterior_or_line)."""
    kind = shapely.get_type_id(geom)
    if kind in (1, 2):  # LineString, LinearRing
        return [(shapely.get_coordinates(geom), True)]
    if kind == 3:  # Polygon
        chains = [(shapely.get_coordinates(shapely.get_exterior_ring(geom)), True)]
        n_int = int(shapely.get_num_interior_rings(geom))
        chains += [(shapely.get_coordinates(shapely.get_interior_ring(geom, i)), False)
                   for i in range(n_int)]
        return chains
    if kind in (4, 5, 6, 7):  # Multi* and collections
        out: list[tuple[FloatArray, bool]] = []
        for part in shapely.get_parts(geom):
            out.extend(_rings(part))
        return out
    return []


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

    @classmethod
    def build(cls, geoms: ObjArray) -> EdgeIndex:
        """Split ``geoms`` (F,) into edges and build the trees (once per map)."""
        starts, ends, feats, chains, outers = [], [], [], [], []
        counts = np.zeros(len(geoms), dtype=np.int64)
        n_chain = 0
        for f, geom in enumerate(geoms):
            rings = sorted(_rings(geom), key=lambda r: not r[1])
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
        a, d = self.a[ei], self.d[ei]
        ap = pts[qi] - a
        dd = np.einsum("ij,ij->i", d, d)
        t = np.einsum("ij,ij->i", ap, d) / np.maximum(dd, 1e-300)
        np.clip(t, 0.0, 1.0, out=t)
        off = d * t[:, None] - ap
        dist2 = np.einsum("ij,ij->i", off, off)
        keep = dist2 <= rad[qi] ** 2
        qi, fi, dist2, off = qi[keep], self.feature[ei[keep]], dist2[keep], off[keep]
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

    # -- rays --------------------------------------------------------------------

    def first_hit(self, origins: FloatArray, azimuth: FloatArray, max_range: FloatArray,
                  ) -> tuple[IntArray, FloatArray]:
        """First edge crossed by each ray ``origin + s * (cos az, sin az)``, 0 <= s <= max.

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
            qi, ei = self._crossing(origins[lo:hi], ends[lo:hi])
            if not len(qi):
                continue
            o, uu, a, d = origins[lo + qi], u[lo + qi], self.a[ei], self.d[ei]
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
            order = np.lexsort((s, qi))
            qs = qi[order]
            first = np.ones(len(qs), dtype=bool)
            first[1:] = qs[1:] != qs[:-1]
            sel = order[first]
            hit[lo + qi[sel]] = self.feature[ei[sel]]
            rng[lo + qi[sel]] = s[sel]
        return hit, rng

    def _crossing(self, origins: FloatArray, ends: FloatArray) -> tuple[IntArray, IntArray]:
        """(ray, edge) pairs whose closed segments intersect, as an STRtree 'intersects' query.

        Same pairs in the same order as ``edge_tree.query(rays, predicate="intersects")``
        (the tree's envelope traversal, filtered): the envelope query is cheap, and the
        orientation signs of the four endpoints settle almost every pair in numpy
        (a GEOS predicate per pair costs ~10x more). A pair whose signs are not certain
        in float64 (touching, collinear, or within a rounding bound of either) is left
        to GEOS, so the result is GEOS's exactly.
        """
        rays = shapely.linestrings(np.stack([origins, ends], axis=1))
        qi, ei = self.edge_tree.query(rays)
        if not len(qi):
            return qi, ei
        # 1-D coordinate arrays: gathering them is several times faster than (M, 2) rows
        px, py = origins[:, 0][qi], origins[:, 1][qi]
        rx, ry = (ends[:, 0] - origins[:, 0])[qi], (ends[:, 1] - origins[:, 1])[qi]
        ax, ay = self.a[:, 0][ei], self.a[:, 1][ei]
        bx, by = self.b[:, 0][ei], self.b[:, 1][ei]
        # sides of the edge's end points relative to the ray's line
        s_ab = _side(rx, ry, ax - px, ay - py) * _side(rx, ry, bx - px, by - py)
        open_ = np.flatnonzero(s_ab != 1)  # 1: both strictly on one side, certainly apart
        qi, ei, s_ab = qi[open_], ei[open_], s_ab[open_]
        px, py, ax, ay = px[open_], py[open_], ax[open_], ay[open_]
        ex, ey = ends[:, 0][qi], ends[:, 1][qi]  # not px + rx: that is rounded
        # sides of the ray's end points relative to the edge's line
        dx, dy = bx[open_] - ax, by[open_] - ay
        s_pe = _side(dx, dy, px - ax, py - ay) * _side(dx, dy, ex - ax, ey - ay)
        keep = (s_ab == -1) & (s_pe == -1)  # proper crossing, certainly intersects
        unsure = np.flatnonzero((s_pe != 1) & ~keep)
        if len(unsure):
            # prepared, as the tree's predicate query (GEOS treats a zero-length
            # line differently in the prepared and the plain predicate)
            ray_geoms = rays[qi[unsure]]
            shapely.prepare(ray_geoms)
            keep[unsure] = shapely.intersects(ray_geoms, self.edge_tree.geometries[ei[unsure]])
        return qi[keep], ei[keep]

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
        outer_count = np.bincount(self.feature[self.outer], minlength=len(self.feat_start) - 1)
        counts = outer_count[feature]
        valid = counts > 0
        if not np.any(valid):
            return az_min, az_max
        pairs = np.flatnonzero(valid)
        counts = counts[pairs]
        starts = np.zeros(len(pairs), dtype=np.int64)
        np.cumsum(counts[:-1], out=starts[1:])
        pair_of = np.repeat(np.arange(len(pairs)), counts)
        edge = (self.feat_start[feature[pairs]][pair_of]
                + (np.arange(counts.sum()) - starts[pair_of]))
        o = origins[pairs][pair_of]
        va, vb = self.a[edge] - o, self.a[edge] + self.d[edge] - o
        th_a = np.arctan2(va[:, 1], va[:, 0])
        delta = _wrap(np.arctan2(vb[:, 1], vb[:, 0]) - th_a)
        chain = self.chain[edge]
        block = np.ones(len(edge), dtype=bool)
        block[1:] = (chain[1:] != chain[:-1]) | (pair_of[1:] != pair_of[:-1])
        block_start = np.flatnonzero(block)
        block_id = np.cumsum(block) - 1
        ref = th_a[starts][pair_of]  # bearing of the feature's first vertex
        th0 = ref + _wrap(th_a[block_start][block_id] - ref)
        csum = np.cumsum(delta)
        before = (csum - delta)[block_start][block_id]
        th_end = th0 + (csum - before)
        lo = np.minimum(np.minimum.reduceat(th_end, starts), np.minimum.reduceat(th0, starts))
        hi = np.maximum(np.maximum.reduceat(th_end, starts), np.maximum.reduceat(th0, starts))
        winding = np.add.reduceat(delta, block_start)
        closed = np.abs(winding) > np.pi
        inside = np.zeros(len(pairs), dtype=bool)
        inside[pair_of[block_start][closed]] = True
        ref_p = th_a[starts]
        lo[inside], hi[inside] = ref_p[inside] - np.pi, ref_p[inside] + np.pi
        hi = np.minimum(hi, lo + 2.0 * np.pi)
        az_min[pairs], az_max[pairs] = lo, hi
        return az_min, az_max
