"""IoU cost matrices and thresholded optimal assignment (scipy)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_NO_MATCHES = np.empty((0, 2), np.int64)
_NO_MATCHES.flags.writeable = False


def iou_matrix(a: FloatArray, b: FloatArray) -> FloatArray:
    """Pairwise IoU of boxes ``a (M, 4)`` and ``b (N, 4)`` (xyxy, px) -> (M, N).

    Pairs whose union is empty (degenerate boxes) have IoU 0.
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    wh = np.minimum(a[:, None, 2:], b[None, :, 2:])
    wh -= lo
    np.maximum(wh, 0.0, out=wh)
    inter = wh[..., 0] * wh[..., 1]
    size_a, size_b = a[:, 2:] - a[:, :2], b[:, 2:] - b[:, :2]
    union = np.add.outer(size_a[:, 0] * size_a[:, 1], size_b[:, 0] * size_b[:, 1])
    union -= inter
    out = np.zeros_like(inter)
    np.divide(inter, union, out=out, where=union > 0.0)
    return out


def assign_pairs(cost: FloatArray, cost_limit: float) -> tuple[IntArray, IntArray]:
    """The matched ``(rows, columns)`` of :func:`assign`, without the unmatched ones."""
    gain = cost - cost_limit
    np.minimum(gain, 0.0, out=gain)  # a pair over the limit gains nothing
    rows, cols = linear_sum_assignment(gain)
    ok = cost[rows, cols] <= cost_limit
    return rows[ok], cols[ok]


def assign(cost: FloatArray, cost_limit: float
           ) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """:func:`linear_assignment` as four index arrays, for the tracker's hot path.

    Returns:
        ``(matched rows, their columns, unmatched rows, unmatched columns)``, int64;
        ``cost`` must have at least one row and one column.
    """
    m, n = cost.shape
    rows, cols = assign_pairs(cost, cost_limit)
    used_rows, used_cols = np.zeros(m, np.bool_), np.zeros(n, np.bool_)
    used_rows[rows] = True
    used_cols[cols] = True
    return rows, cols, (~used_rows).nonzero()[0], (~used_cols).nonzero()[0]


def linear_assignment(cost: FloatArray, cost_limit: float
                      ) -> tuple[IntArray, IntArray, IntArray]:
    """Minimum-cost matching where no matched pair costs more than ``cost_limit``.

    Solves the same problem as ``lap.lapjv(cost, extend_cost=True,
    cost_limit=...)`` (what ByteTrack uses), which pads the (M, N) matrix to
    (M+N, M+N) with dummies of ``cost_limit / 2`` per unmatched row and column.
    Its total is ``const + sum over matches of (cost - cost_limit)``, so it is the
    maximum-weight matching on gains ``cost_limit - cost`` over the pairs within
    the limit. That is solved here on the (M, N) matrix itself:
    :func:`scipy.optimize.linear_sum_assignment` on ``min(cost - cost_limit, 0)``
    (pairs over the limit gain nothing), then pairs over the limit are dropped.

    Returns:
        ``(matches (P, 2) [row, col], unmatched_rows, unmatched_cols)``, int64.
    """
    m, n = cost.shape
    if m == 0 or n == 0:
        return _NO_MATCHES, np.arange(m, dtype=np.int64), np.arange(n, dtype=np.int64)
    rows, cols, free_rows, free_cols = assign(cost, cost_limit)
    matches = np.empty((len(rows), 2), np.int64)
    matches[:, 0], matches[:, 1] = rows, cols
    return matches, free_rows, free_cols
