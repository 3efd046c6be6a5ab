"""Per-track time cells of observations: the views and the stride subsample.

:func:`view_rows` picks the observation whose camera stands for each one in the
visibility tests (``visibility_stride_s``); :func:`stride_sample` keeps one
observation per track and clock cell for the association update
(``association_stride_s``). Both sort the observations into per-track runs of one
cell (:func:`_cell_runs`).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Slack (in strides) of the cell boundaries against rounding, for clocks too large
#: for whole microseconds (:func:`_cells`).
_STRIDE_EPS = 1e-6
#: Largest |time| (s) counted in whole microseconds exactly by a float64 (2**53 us,
#: the year 2255 as Unix time).
_MAX_US_CLOCK_S = 2.0 ** 53 / 1e6


def view_rows(track_index: IntArray, t_s: FloatArray, stride_s: float) -> IntArray:
    """The observation whose view stands for each observation (``visibility_stride_s``).

    A track's observations fall into intervals of ``stride_s`` seconds counted from
    the track's first observation; an interval's view is its earliest observation
    (the lowest index among equal times). ``stride_s`` 0: each observation is its
    own view.

    Args:
        track_index: (N,) track of each observation.
        t_s: (N,) observation times (s).
        stride_s: interval length (s), >= 0.

    Returns:
        int64 (N,) index of each observation's view, of the same track; ``out[out]
        == out``.
    """
    n = len(track_index)
    if stride_s <= 0.0 or n == 0:
        return np.arange(n, dtype=np.int64)
    order, new = _cell_runs(track_index, t_s, stride_s, from_track_start=True)
    out = np.empty(n, dtype=np.int64)
    out[order] = order[np.flatnonzero(new)][np.cumsum(new) - 1]
    return out


def _cell_runs(track_index: IntArray, t_s: FloatArray, stride_s: float,
               from_track_start: bool) -> tuple[IntArray, BoolArray]:
    """Observations sorted by (track, time, index), and where each run of one track's
    observations in one ``stride_s`` cell starts. Cells are ``floor(t / stride_s)``
    of the time since the track's first observation (``from_track_start``) or of the
    clock itself (the same cells for every track)."""
    n = len(track_index)
    order = np.lexsort((np.arange(n), t_s, track_index))
    track, t = track_index[order], t_s[order]
    head = np.ones(n, dtype=bool)
    head[1:] = track[1:] != track[:-1]
    first = t[np.flatnonzero(head)][np.cumsum(head) - 1] if from_track_start else None
    cell = _cells(t, stride_s, first)
    new = head.copy()
    new[1:] |= cell[1:] != cell[:-1]
    return order, new


def _cells(t_s: FloatArray, stride_s: float, since: FloatArray | None) -> npt.NDArray[np.generic]:
    """``floor((t - since) / stride_s)`` (``since`` None: of the clock itself).

    Counted in whole microseconds, so that a frame at an exact multiple of the
    stride falls in the cell it starts, on a robot clock that counts from boot and
    on one that counts Unix time (1.7e9 s, where a float's own rounding is 1e-7 s)
    alike: the same frames land in the same cells either way. Clocks beyond
    :data:`_MAX_US_CLOCK_S` use the float quotient with a slack of
    :data:`_STRIDE_EPS` strides.
    """
    if np.all(np.abs(t_s) < _MAX_US_CLOCK_S):
        us = np.rint(t_s * 1e6).astype(np.int64)
        if since is not None:
            us -= np.rint(since * 1e6).astype(np.int64)
        return us // max(1, round(stride_s * 1e6))
    t = t_s if since is None else t_s - since
    return np.floor(t / stride_s + _STRIDE_EPS)


def stride_sample(track_index: IntArray, t_s: FloatArray, stride_s: float,
                  ) -> tuple[IntArray, FloatArray] | None:
    """One observation per track and ``stride_s`` cell of the clock (``association_stride_s``).

    The cells are ``floor(t / stride_s)`` of the observations' own clock, the same
    for every track, so tracks seen in the same frames keep the same frames. A
    cell's observation is its earliest (the lowest index among equal times) and
    stands for all of the track's observations in that cell.

    Args:
        track_index: (N,) track of each observation.
        t_s: (N,) observation times (s).
        stride_s: cell length (s), >= 0.

    Returns:
        ``(keep, weight)``: int64 indices of the kept observations in their input
        order and how many observations each stands for (>= 1, summing to N); None
        when nothing would be dropped (``stride_s`` 0, or one observation per cell).
    """
    n = len(track_index)
    if stride_s <= 0.0 or n < 2:
        return None
    order, head = _cell_runs(track_index, t_s, stride_s, from_track_start=False)
    starts = np.flatnonzero(head)
    if len(starts) == n:
        return None
    keep = order[starts]
    weight = np.diff(np.append(starts, n)).astype(np.float64)
    back = np.argsort(keep)
    return keep[back].astype(np.int64), weight[back]
