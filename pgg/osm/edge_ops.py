"""Array primitives of the edge index: ray fans, angles, orientation signs, chains.

Plain numpy (and shapely, for splitting a geometry into its chains) used by
:class:`pgg.osm.index.EdgeIndex`: grouping consecutive rays into fans that share
one tree query, wrapping angles bit for bit, the first minimum of each run of a
sorted key, and an orientation sign that is exact wherever it is not 0.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import shapely

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

#: Rays in one fan (one tree query); larger fans have larger envelopes.
FAN_MAX = 8
#: Largest azimuth step (rad) between consecutive rays of one fan: FAN_MAX steps
#: stay below pi, as :meth:`pgg.osm.index.EdgeIndex._crossing`'s wedge test needs.
FAN_STEP_RAD = 0.2
#: Relative rounding bound of :func:`side`'s determinant (the exact bound is
#: ~3.3e-16 of ``|left| + |right|``; this leaves a wide margin).
_ORIENT_REL_ERR = 1e-12


def fan_starts(origins: FloatArray, azimuth: FloatArray) -> IntArray:
    """First ray of each fan: runs of up to FAN_MAX consecutive rays from one origin
    whose azimuth increases by 1e-9 to FAN_STEP_RAD rad from ray to ray."""
    n = len(azimuth)
    brk = np.ones(n, dtype=bool)
    if n > 1:
        step = azimuth[1:] - azimuth[:-1]
        brk[1:] = ((origins[1:, 0] != origins[:-1, 0]) | (origins[1:, 1] != origins[:-1, 1])
                   | ~((step >= 1e-9) & (step <= FAN_STEP_RAD)))
    run = np.flatnonzero(brk)
    pos = np.arange(n) - run[np.cumsum(brk) - 1]
    starts: IntArray = np.flatnonzero(pos % FAN_MAX == 0).astype(np.int64)
    return starts


def wrap(angle: FloatArray) -> FloatArray:
    """Wrap radians into [-pi, pi): ``(angle + pi) % (2 pi) - pi``, bit for bit."""
    shifted = angle + np.pi
    # the remainder is the identity on [0, 2 pi); compute it only elsewhere
    out = np.flatnonzero(~((shifted >= 0.0) & (shifted < 2.0 * np.pi)))
    if len(out):
        shifted[out] %= 2.0 * np.pi
    wrapped: FloatArray = shifted - np.pi
    return wrapped


def first_min_per_run(group: IntArray, value: FloatArray) -> IntArray:
    """Index of the first smallest ``value`` in each run of equal ``group`` values.

    The same rows as ``order = np.lexsort((value, group))`` followed by the first
    row of each group, for ``group`` sorted ascending (a stable lexsort keeps the
    first of tied values); an unsorted ``group`` takes that lexsort. ``value``
    must not hold NaN.
    """
    if len(group) == 0:
        return np.zeros(0, dtype=np.int64)
    if np.any(group[1:] < group[:-1]):
        order = np.lexsort((value, group))
        first = np.ones(len(order), dtype=bool)
        first[1:] = group[order][1:] != group[order][:-1]
        out: IntArray = order[first]
        return out
    head = np.ones(len(group), dtype=bool)
    head[1:] = group[1:] != group[:-1]
    starts = np.flatnonzero(head)
    run = np.cumsum(head) - 1
    at_min = np.flatnonzero(value == np.minimum.reduceat(value, starts)[run])
    # the first row at the minimum of each run
    keep = np.ones(len(at_min), dtype=bool)
    keep[1:] = run[at_min[1:]] != run[at_min[:-1]]
    return at_min[keep].astype(np.int64, copy=False)



def side(dx: FloatArray, dy: FloatArray, rx: FloatArray, ry: FloatArray) -> IntArray:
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


def coordinate_chains(geom: object) -> list[tuple[FloatArray, bool]]:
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
            out.extend(coordinate_chains(part))
        return out
    return []
