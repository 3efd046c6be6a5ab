"""IoU cost matrices and thresholded optimal assignment (scipy)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def iou_matrix(a: FloatArray, b: FloatArray) -> FloatArray:
    """Pairwise IoU of boxes ``a (M, 4)`` and ``b (N, 4)`` (xyxy, px) -> (M, N)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = np.clip(rb - lt, 0.0, None)
    inter = wh[..., 0] * wh[..., 1]
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    out: FloatArray = np.where(union > 0.0, inter / np.where(union > 0.0, union, 1.0), 0.0)
    return out


def linear_assignment(cost: FloatArray, cost_limit: float
                      ) -> tuple[IntArray, IntArray, IntArray]:
    """Minimum-cost matching where no matched pair costs more than ``cost_limit``.

    Solves the same problem as ``lap.lapjv(cost, extend_cost=True,
    cost_limit=...)`` (what ByteTrack uses): the (M, N) matrix is padded to
    (M+N, M+N) with dummy entries of ``cost_limit / 2``, so leaving a row and a
    column unmatched is cheaper than any pair above the limit.

    Returns:
        ``(matches (P, 2) [row, col], unmatched_rows, unmatched_cols)``, int64.
    """
    m, n = cost.shape
    if m == 0 or n == 0:
        return (np.empty((0, 2), np.int64), np.arange(m, dtype=np.int64),
                np.arange(n, dtype=np.int64))
    ext = np.full((m + n, m + n), cost_limit / 2.0)
    ext[m:, n:] = 0.0
    ext[:m, :n] = np.where(cost > cost_limit, cost_limit + 1.0, cost)
    rows, cols = linear_sum_assignment(ext)
    keep = (rows < m) & (cols < n)
    keep[keep] = cost[rows[keep], cols[keep]] <= cost_limit
    matches = np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)
    free_rows = np.ones(m, np.bool_)
    free_rows[matches[:, 0]] = False
    free_cols = np.ones(n, np.bool_)
    free_cols[matches[:, 1]] = False
    return matches, np.flatnonzero(free_rows), np.flatnonzero(free_cols)
