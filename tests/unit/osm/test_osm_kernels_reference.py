"""The EdgeIndex kernels against their first, straightforward implementations.

``first_hit`` (fan envelope queries, wedge and side rejection), ``angular_extent``
(per-chain unwrapping) and ``nearest`` were rewritten for speed; the outputs must
be the same bit for bit (``angular_extent``: to rounding, as its unwrapping no
longer drifts with the other pairs of the call). The reference functions below
are the previous code, kept verbatim apart from taking the index as an argument:
one tree query per ray (``edge_tree.query(rays)``), every envelope pair through
the orientation tests.
They run over random rays, fans like the visibility test's, rays through shared
corners and along walls, and random points, on two real maps.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from pgg.osm import OsmMap, load_map
from pgg.osm.edge_ops import fan_starts as _fan_starts
from pgg.osm.edge_ops import first_min_per_run as _first_min_per_run
from pgg.osm.edge_ops import side as _side
from pgg.osm.edge_ops import wrap as _wrap
from pgg.osm.index import CHUNK, EdgeIndex

DATA = Path(__file__).resolve().parents[2] / "data" / "osm"


# -- the reference implementations (the code before the rewrite) ---------------------

def _ref_wrap(angle: np.ndarray) -> np.ndarray:
    out: np.ndarray = (angle + np.pi) % (2.0 * np.pi) - np.pi
    return out


def _ref_crossing(ix: EdgeIndex, origins: np.ndarray, ends: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray]:
    rays = shapely.linestrings(np.stack([origins, ends], axis=1))
    qi, ei = ix.edge_tree.query(rays)
    if not len(qi):
        return qi, ei
    px, py = origins[:, 0][qi], origins[:, 1][qi]
    rx, ry = (ends[:, 0] - origins[:, 0])[qi], (ends[:, 1] - origins[:, 1])[qi]
    ax, ay = ix.a[:, 0][ei], ix.a[:, 1][ei]
    bx, by = ix.b[:, 0][ei], ix.b[:, 1][ei]
    s_ab = _side(rx, ry, ax - px, ay - py) * _side(rx, ry, bx - px, by - py)
    open_ = np.flatnonzero(s_ab != 1)
    qi, ei, s_ab = qi[open_], ei[open_], s_ab[open_]
    px, py, ax, ay = px[open_], py[open_], ax[open_], ay[open_]
    ex, ey = ends[:, 0][qi], ends[:, 1][qi]
    dx, dy = bx[open_] - ax, by[open_] - ay
    s_pe = _side(dx, dy, px - ax, py - ay) * _side(dx, dy, ex - ax, ey - ay)
    keep = (s_ab == -1) & (s_pe == -1)
    unsure = np.flatnonzero((s_pe != 1) & ~keep)
    if len(unsure):
        ray_geoms = rays[qi[unsure]]
        shapely.prepare(ray_geoms)
        keep[unsure] = shapely.intersects(ray_geoms, ix.edge_tree.geometries[ei[unsure]])
    return qi[keep], ei[keep]


def _ref_first_hit(ix: EdgeIndex, origins: np.ndarray, azimuth: np.ndarray,
                   max_range: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(origins)
    hit = np.full(n, -1, dtype=np.int64)
    rng = np.full(n, np.inf)
    if n == 0 or len(ix.a) == 0:
        return hit, rng
    u = np.column_stack([np.cos(azimuth), np.sin(azimuth)])
    ends = origins + u * max_range[:, None]
    for lo in range(0, n, CHUNK):
        hi = min(lo + CHUNK, n)
        qi, ei = _ref_crossing(ix, origins[lo:hi], ends[lo:hi])
        if not len(qi):
            continue
        o, uu, a, d = origins[lo + qi], u[lo + qi], ix.a[ei], ix.d[ei]
        ao = a - o
        den = uu[:, 0] * d[:, 1] - uu[:, 1] * d[:, 0]
        s_num = ao[:, 0] * d[:, 1] - ao[:, 1] * d[:, 0]
        parallel = np.abs(den) < 1e-12 * np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-300)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(parallel, 0.0, s_num / np.where(parallel, 1.0, den))
        p_a = np.einsum("ij,ij->i", ao, uu)
        p_b = p_a + np.einsum("ij,ij->i", d, uu)
        s = np.where(parallel, np.maximum(np.minimum(p_a, p_b), 0.0), s)
        s = np.maximum(s, 0.0)
        order = np.lexsort((s, qi))
        qs = qi[order]
        first = np.ones(len(qs), dtype=bool)
        first[1:] = qs[1:] != qs[:-1]
        sel = order[first]
        hit[lo + qi[sel]] = ix.feature[ei[sel]]
        rng[lo + qi[sel]] = s[sel]
    return hit, rng


def _ref_angular_extent(ix: EdgeIndex, feature: np.ndarray, origins: np.ndarray,
                        ) -> tuple[np.ndarray, np.ndarray]:
    m = len(feature)
    az_min, az_max = np.full(m, np.nan), np.full(m, np.nan)
    outer_count = np.bincount(ix.feature[ix.outer], minlength=len(ix.feat_start) - 1)
    counts = outer_count[feature]
    valid = counts > 0
    if not np.any(valid):
        return az_min, az_max
    pairs = np.flatnonzero(valid)
    counts = counts[pairs]
    starts = np.zeros(len(pairs), dtype=np.int64)
    np.cumsum(counts[:-1], out=starts[1:])
    pair_of = np.repeat(np.arange(len(pairs)), counts)
    edge = (ix.feat_start[feature[pairs]][pair_of]
            + (np.arange(counts.sum()) - starts[pair_of]))
    o = origins[pairs][pair_of]
    va, vb = ix.a[edge] - o, ix.a[edge] + ix.d[edge] - o
    th_a = np.arctan2(va[:, 1], va[:, 0])
    delta = _ref_wrap(np.arctan2(vb[:, 1], vb[:, 0]) - th_a)
    chain = ix.chain[edge]
    block = np.ones(len(edge), dtype=bool)
    block[1:] = (chain[1:] != chain[:-1]) | (pair_of[1:] != pair_of[:-1])
    block_start = np.flatnonzero(block)
    block_id = np.cumsum(block) - 1
    ref = th_a[starts][pair_of]
    th0 = ref + _ref_wrap(th_a[block_start][block_id] - ref)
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


def _ref_nearest(ix: EdgeIndex, pts: np.ndarray, rad: np.ndarray,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    boxes = shapely.box(pts[:, 0] - rad, pts[:, 1] - rad, pts[:, 0] + rad, pts[:, 1] + rad)
    qi, ei = ix.edge_tree.query(boxes)
    a, d = ix.a[ei], ix.d[ei]
    ap = pts[qi] - a
    dd = np.einsum("ij,ij->i", d, d)
    t = np.einsum("ij,ij->i", ap, d) / np.maximum(dd, 1e-300)
    np.clip(t, 0.0, 1.0, out=t)
    off = d * t[:, None] - ap
    dist2 = np.einsum("ij,ij->i", off, off)
    keep = dist2 <= rad[qi] ** 2
    qi, fi, dist2, off = qi[keep], ix.feature[ei[keep]], dist2[keep], off[keep]
    pq, pa = ix.area_tree.query(shapely.points(pts), predicate="within")
    if len(pq):
        qi = np.concatenate([pq, qi])
        fi = np.concatenate([ix.area_ids[pa], fi])
        dist2 = np.concatenate([np.zeros(len(pq)), dist2])
        off = np.concatenate([np.zeros((len(pq), 2)), off])
    n_feat = max(len(ix.feat_start) - 1, 1)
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
    frac = dist2 / (2.0 * float(dist2.max()) + 1.0) if len(dist2) else dist2
    order = np.argsort(qi + frac, kind="stable")
    return qi[order].astype(np.int64), fi[order], np.sqrt(dist2[order]), off[order]


# -- inputs ---------------------------------------------------------------------------

@pytest.fixture(scope="module", params=["vaduz_centre", "krems_centre"])
def osm(request: pytest.FixtureRequest) -> OsmMap:
    return load_map(DATA / f"{request.param}.osm.gz")


def _rays(ix: EdgeIndex, case: str, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origins (N, 2), azimuth (N,), max_range (N,)) of one kind of ray set."""
    rng = np.random.default_rng(seed)
    lo, hi = ix.a.min(axis=0) - 20.0, ix.a.max(axis=0) + 20.0
    n = 1500
    if case == "random":
        return (rng.uniform(lo, hi, (n, 2)), rng.uniform(-np.pi, np.pi, n),
                rng.uniform(0.0, 300.0, n))
    if case in ("fans", "fans_from_vertices"):
        # like the visibility test: 7 rays across a bearing interval, one origin per fan
        # (several fans from one camera), ranges from a few metres to a few hundred
        m = n // 7
        if case == "fans":
            cam = np.repeat(rng.uniform(lo, hi, (m // 3 + 1, 2)), 3, axis=0)[:m]
        else:  # from building corners, through shared walls
            cam = ix.a[rng.integers(0, len(ix.a), m)]
        width = rng.choice([0.0, 0.01, 0.3, 1.0, 1.6], m)
        az = rng.uniform(-np.pi, np.pi, m)[:, None] + width[:, None] * np.linspace(0, 1, 7)
        reach = rng.choice([0.0, 5.0, 30.0, 120.0, 400.0], m) * rng.uniform(0.5, 1.0, m)
        return np.repeat(cam, 7, axis=0), az.reshape(-1), np.repeat(reach, 7)
    if case == "through_vertices":  # exactly through corners (shared walls, ties)
        j, k = rng.integers(0, len(ix.a), n), rng.integers(0, len(ix.a), n)
        org = ix.a[j] + rng.choice([0.0, 1.0], n)[:, None] * rng.normal(0.0, 5.0, (n, 2))
        v = ix.a[k] - org
        return org, np.arctan2(v[:, 1], v[:, 0]), np.hypot(v[:, 0], v[:, 1]) * \
            rng.choice([0.5, 1.0, 2.0], n)
    if case == "along_edges":  # collinear with a wall, from its start or before it
        j = rng.integers(0, len(ix.a), n)
        d = ix.d[j]
        org = ix.a[j] - rng.choice([0.0, 1.0], n)[:, None] * d
        return org, np.arctan2(d[:, 1], d[:, 0]), 2.0 * np.hypot(d[:, 0], d[:, 1])
    raise AssertionError(case)


def _same(new: tuple[np.ndarray, ...], ref: tuple[np.ndarray, ...]) -> None:
    assert len(new) == len(ref)
    for x, y in zip(new, ref, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y, strict=True)  # bit for bit, NaN where NaN


# -- tests ----------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["building", "path"])
@pytest.mark.parametrize("case", ["random", "fans", "fans_from_vertices", "through_vertices",
                                  "along_edges"])
def test_first_hit_equals_reference(osm: OsmMap, kind: str, case: str) -> None:
    ix = osm._edges(kind)  # type: ignore[arg-type]
    origins, az, reach = _rays(ix, case, 3)
    hit, rng_m = ix.first_hit(origins, az, reach)
    _same((hit, rng_m), _ref_first_hit(ix, origins, az, reach))
    assert np.any(hit >= 0)
    if case.startswith("fans"):
        assert len(_fan_starts(origins, az)) < 0.6 * len(az)  # most fans were grouped


@pytest.mark.parametrize("case", ["fans", "fans_from_vertices", "through_vertices"])
def test_crossing_of_fans_equals_reference(osm: OsmMap, case: str) -> None:
    ix = osm._edges("building")
    origins, az, reach = _rays(ix, case, 4)
    ends = origins + reach[:, None] * np.column_stack([np.cos(az), np.sin(az)])
    _same(ix._crossing(origins, ends, _fan_starts(origins, az)),
          _ref_crossing(ix, origins, ends))


def test_fan_starts() -> None:
    org = np.zeros((12, 2))
    org[9:] = 1.0
    az = np.array([0.0, 0.1, 0.2, 0.2, 0.3, 0.6, 0.4, 0.45, 0.46, 0.47, 0.48, 0.49])
    # breaks: a repeat (0.2), a step > 0.2, a decrease, a new origin
    np.testing.assert_array_equal(_fan_starts(org, az), [0, 3, 5, 6, 9])
    many = np.linspace(0.0, 1.0, 20)
    np.testing.assert_array_equal(_fan_starts(np.zeros((20, 2)), many), [0, 8, 16])


@pytest.mark.parametrize("kind", ["building", "path"])
def test_angular_extent_equals_reference(osm: OsmMap, kind: str) -> None:
    ix = osm._edges(kind)  # type: ignore[arg-type]
    rng = np.random.default_rng(8)
    n = 3000
    feat = rng.integers(0, len(ix.feat_start) - 1, n)
    lo, hi = ix.a.min(axis=0), ix.a.max(axis=0)
    origins = rng.uniform(lo, hi, (n, 2))
    geoms = osm.features(kind).geoms[feat]  # type: ignore[arg-type]
    inner = shapely.get_coordinates(shapely.point_on_surface(geoms))
    origins[: n // 5] = inner[: n // 5]  # inside the footprint: the full circle
    origins[n // 5: n // 4] = ix.a[ix.feat_start[feat[n // 5: n // 4]]]  # on a vertex
    # The reference unwraps with one running sum over every pair in the call, so
    # its ends drift with what was summed before them; the kernel takes each end's
    # own bearing plus the whole turns the sum says: equal to rounding.
    new, ref = ix.angular_extent(feat, origins), _ref_angular_extent(ix, feat, origins)
    for x, y in zip(new, ref, strict=True):
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        np.testing.assert_allclose(x, y, rtol=0.0, atol=1e-9)
    # ... and each pair's interval is its own, bit for bit, whatever else is asked
    # (windows grounded together give what each gives alone), unless the origin
    # lies on the feature's outline (the first quarter: a chain through it)
    for i in rng.choice(np.arange(n // 4, n), 50, replace=False).tolist():
        alone = ix.angular_extent(feat[i:i + 1], origins[i:i + 1])
        _same(alone, (new[0][i:i + 1], new[1][i:i + 1]))
    half = ix.angular_extent(feat[n // 2:], origins[n // 2:])
    _same(half, (new[0][n // 2:], new[1][n // 2:]))


def test_wrap_equals_reference() -> None:
    x = np.concatenate([np.random.default_rng(1).uniform(-20.0, 20.0, 10000),
                        [-np.pi, np.pi, 0.0, -0.0, 2 * np.pi, -2 * np.pi, 3 * np.pi,
                         math.nextafter(np.pi, 0.0), math.nextafter(-np.pi, 0.0)]])
    _same((_wrap(x),), (_ref_wrap(x),))


@pytest.mark.parametrize("kind", ["building", "path"])
def test_nearest_equals_reference(osm: OsmMap, kind: str) -> None:
    ix = osm._edges(kind)  # type: ignore[arg-type]
    rng = np.random.default_rng(9)
    n = 3000
    lo, hi = ix.a.min(axis=0), ix.a.max(axis=0)
    pts = rng.uniform(lo, hi, (n, 2))
    pts[: n // 10] = ix.a[rng.integers(0, len(ix.a), n // 10)]  # on vertices
    rad = rng.choice([0.0, 2.0, 10.0, 40.0], n)
    _same(ix.nearest(pts, rad), _ref_nearest(ix, pts, rad))


def _ref_first_min_per_run(group: np.ndarray, value: np.ndarray) -> np.ndarray:
    order = np.lexsort((value, group))
    qs = group[order]
    first = np.ones(len(qs), dtype=bool)
    first[1:] = qs[1:] != qs[:-1]
    out: np.ndarray = order[first]
    return out


@pytest.mark.parametrize("seed", range(4))
def test_first_min_per_run_equals_lexsort(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(300):
        n = int(rng.integers(0, 40))
        group = rng.integers(0, 6, n).astype(np.int64)
        if rng.random() < 0.7:
            group = np.sort(group)  # sorted: the fast path; unsorted: the lexsort
        value = rng.integers(0, 4, n).astype(np.float64)  # many ties
        value[rng.random(n) < 0.1] = -0.0
        np.testing.assert_array_equal(_first_min_per_run(group, value),
                                      _ref_first_min_per_run(group, value), strict=True)


def _ref_fan_rays(fan_starts: np.ndarray, fan_n: np.ndarray, n: int, gi: np.ndarray,
                  ei: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every ray of a fan against every edge of the fan (the code before the span test)."""
    per_fan = np.bincount(gi, minlength=len(fan_starts))
    fan_first = np.cumsum(per_fan) - per_fan
    fan_of = np.repeat(np.arange(len(fan_starts)), fan_n)
    k = per_fan[fan_of]
    qi = np.repeat(np.arange(n), k)
    pos = np.arange(len(qi)) - np.repeat(np.cumsum(k) - k, k)
    return qi, ei[fan_first[fan_of][qi] + pos]


@pytest.mark.parametrize("case", ["fans", "fans_from_vertices", "through_vertices"])
def test_fan_rays_keep_every_crossing_pair(osm: OsmMap, case: str) -> None:
    """The span test drops only pairs that do not intersect, and keeps the order."""
    ix = osm._edges("building")
    origins, az, reach = _rays(ix, case, 5)
    ends = origins + reach[:, None] * np.column_stack([np.cos(az), np.sin(az)])
    starts = _fan_starts(origins, az)
    fan_n = np.append(starts[1:], len(az)) - starts
    lo, hi = np.minimum(origins, ends), np.maximum(origins, ends)
    boxes = shapely.box(np.minimum.reduceat(lo[:, 0], starts),
                        np.minimum.reduceat(lo[:, 1], starts),
                        np.maximum.reduceat(hi[:, 0], starts),
                        np.maximum.reduceat(hi[:, 1], starts))
    gi, ei = ix.edge_tree.query(boxes)
    r = ends - origins
    qi, ej = ix._fan_rays(origins[:, 0], origins[:, 1], r[:, 0], r[:, 1], starts, fan_n, gi, ei)
    ref_q, ref_e = _ref_fan_rays(starts, fan_n, len(az), gi, ei)
    # a subsequence of the full pairing (ray-major, each ray's edges in tree order) ...
    position = {pair: i for i, pair in enumerate(zip(ref_q.tolist(), ref_e.tolist(), strict=True))}
    where = np.array([position[pair] for pair in zip(qi.tolist(), ej.tolist(), strict=True)])
    assert len(where) and np.all(np.diff(where) > 0)
    # ... holding every pair that intersects
    rays = shapely.linestrings(np.stack([origins, ends], axis=1))
    hits = shapely.intersects(rays[ref_q], ix.edge_tree.geometries[ref_e])
    assert set(zip(ref_q[hits].tolist(), ref_e[hits].tolist(), strict=True)) <= set(
        zip(qi.tolist(), ej.tolist(), strict=True))
    assert len(qi) < 0.5 * len(ref_q)  # and far fewer pairs
