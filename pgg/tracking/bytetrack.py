"""ByteTrack (Zhang et al., ECCV 2022), pgg's own implementation, state in, state out.

One call of :func:`update` is one frame of the reference ``BYTETracker.update``:

1. every confirmed or lost track is predicted to this frame (Kalman, constant
   velocity on ``cx, cy, a, h``);
2. high-score detections (``> track_thresh``) are matched to those tracks by IoU
   (fused with the score), optimal assignment under a cost limit;
3. low-score detections (``(low_thresh, track_thresh]``) rescue the still
   unmatched tracks: the *tracked* ones in the reference, lost ones too with
   ``rescue_lost`` (the default); tracked tracks left over become lost;
4. tracks born on the previous frame (unconfirmed) take the remaining high
   detections or are removed;
5. high detections still left (``>= det_thresh``) start tracks; lost tracks older
   than the buffer are removed; a tracked and a lost track that overlap are
   duplicates and the younger goes.

Each stage is vectorized over tracks and detections: one IoU matrix (all tracks x
all detections) serves the three associations, each one
:func:`scipy.optimize.linear_sum_assignment` on its sub-matrix, and one Kalman
update covers every matched track. With a handful of tracks per frame numpy's
per-call overhead is the cost, so the frame's tracks are held as two tables (one
row per track) and each selection or update is a single indexing operation.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from pgg.errors import Conflict, InvalidInput
from pgg.tracking import box_kalman as kf
from pgg.tracking.config import ByteTrackConfig
from pgg.tracking.matching import assign, assign_pairs, iou_matrix
from pgg.tracking.state import LOST, TRACKED, TrackerState

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


def _first_bad(mask: npt.NDArray[np.bool_] | np.bool_) -> int:
    return int(np.flatnonzero(mask)[0])


def check_detections(boxes: npt.ArrayLike, scores: npt.ArrayLike
                     ) -> tuple[FloatArray, FloatArray]:
    """Validate detections: ``boxes (N, 4)`` xyxy px with positive size, ``scores (N,)`` in [0, 1].

    Raises:
        InvalidInput: naming ``boxes``, ``scores`` or the first bad row (``boxes[3]``).
    """
    try:
        b = np.asarray(boxes, dtype=np.float64)
        s = np.asarray(scores, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("boxes", f"not a numeric array: {exc}") from exc
    if b.size == 0 and b.ndim <= 1:
        b = b.reshape(0, 4)
    if b.ndim != 2 or b.shape[1] != 4:
        raise InvalidInput("boxes", f"expected shape (N, 4) as x1, y1, x2, y2, got {b.shape}")
    if s.shape != (len(b),):
        raise InvalidInput("scores", f"expected shape ({len(b)},), got {s.shape}")
    if _plainly_valid(b, s):
        return b, s
    bad = ~np.isfinite(b).all(axis=1)
    if bad.any():
        raise InvalidInput(f"boxes[{_first_bad(bad)}]", "must be finite")
    bad = (b[:, 2] <= b[:, 0]) | (b[:, 3] <= b[:, 1])
    if bad.any():
        i = _first_bad(bad)
        raise InvalidInput(f"boxes[{i}]", f"need x2 > x1 and y2 > y1, got {b[i].tolist()}")
    bad = ~((s >= 0.0) & (s <= 1.0))
    if bad.any():
        i = _first_bad(bad)
        raise InvalidInput(f"scores[{i}]", f"must be in [0, 1], got {s[i]!r}")
    return b, s  # the fast check was fooled by a float overflow of the sum


def _plainly_valid(b: FloatArray, s: FloatArray) -> bool:
    """Whether boxes (N, 4) and scores (N,) pass :func:`check_detections` in a few
    reductions (NaN or inf makes the sum non-finite, NaN fails every comparison);
    False may still be valid input (a float overflow of the sum)."""
    return len(b) == 0 or bool(math.isfinite(b.sum()) and (b[:, 2:] > b[:, :2]).all()
                               and s.min() >= 0.0 and s.max() <= 1.0)


def _check_groups(boxes: Sequence[npt.ArrayLike], scores: Sequence[npt.ArrayLike],
                  ) -> tuple[FloatArray, FloatArray, list[int]]:
    """:func:`check_detections` of several trackers' detections, concatenated, with
    each tracker's count: one check of the whole for valid input, else each
    tracker's to name the bad field (prefixed ``[g].``)."""
    try:
        parts = [(np.asarray(b_g, dtype=np.float64), np.asarray(s_g, dtype=np.float64))
                 for b_g, s_g in zip(boxes, scores, strict=True)]
    except (TypeError, ValueError):
        parts = []
    if parts and all(b_g.ndim == 2 and b_g.shape[1] == 4 and s_g.shape == (len(b_g),)
                     for b_g, s_g in parts):
        b = np.concatenate([b_g for b_g, _ in parts])
        s = np.concatenate([s_g for _, s_g in parts])
        if _plainly_valid(b, s):
            return b, s, [len(b_g) for b_g, _ in parts]
    checked = []
    for g, (b_g, s_g) in enumerate(zip(boxes, scores, strict=True)):
        try:
            checked.append(check_detections(b_g, s_g))
        except InvalidInput as exc:
            raise InvalidInput(f"[{g}].{exc.field}", exc.reason) from exc
    return (np.concatenate([b_g for b_g, _ in checked]),
            np.concatenate([s_g for _, s_g in checked]), [len(b_g) for b_g, _ in checked])


def _frames_elapsed(state: TrackerState, frame_t: float, cfg: ByteTrackConfig) -> int:
    """Frames since the state's last update (1 for the first frame), at least 1."""
    if not math.isfinite(frame_t):
        raise InvalidInput("frame_t", f"must be a finite time (s), got {frame_t!r}")
    if state.last_t_s is None:
        return 1
    if frame_t <= state.last_t_s:
        raise Conflict(f"frame_t: {frame_t!r} s is not after the tracker state's last frame "
                       f"({state.last_t_s!r} s)")
    return max(1, round((frame_t - state.last_t_s) * cfg.frame_rate))


_DEFAULT = ByteTrackConfig()
_NONE = np.empty(0, np.int64)
_NONE.flags.writeable = False
#: Columns of the per-track integer table ``ints`` inside :func:`update`.
_ID, _START, _END, _LEN, _STATUS, _ACTIVE = range(6)
#: Column of the last matched score in the per-track float table (after the Kalman row).
_SCORE = kf.PACKED


def _match(iou: FloatArray, rows: IntArray, cols: IntArray, det_scores: FloatArray | None,
           cost_limit: float, groups: tuple[IntArray, IntArray] | None,
           ) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Assign tracks ``rows`` to detections ``cols`` on ``1 - IoU`` (``1 - IoU * score``
    when ``det_scores`` is given: the reference's ``fuse_score``).

    ``groups``: the tracker of every track and of every detection (:func:`update_many`;
    ``rows`` and ``cols`` ascending, so grouped by tracker): each tracker's tracks and
    detections are assigned on their own, as its :func:`update` assigns them. None:
    one tracker.

    Returns:
        ``(matched tracks, their detections, unmatched tracks, unmatched detections)``
        as indices into the full track and detection arrays.
    """
    if len(rows) == 0 or len(cols) == 0:
        return _NONE, _NONE, rows, cols
    sim = iou.take(rows, 0).take(cols, 1)
    if det_scores is not None:
        sim *= det_scores.take(cols)
    if groups is None:
        r, c, u_r, u_c = assign(1.0 - sim, cost_limit)
        return rows.take(r), cols.take(c), rows.take(u_r), cols.take(u_c)
    row_g, col_g = groups[0].take(rows), groups[1].take(cols)
    n_groups = int(max(row_g[-1], col_g[-1])) + 1
    # each tracker's block: rows r_at[g]:r_at[g + 1], columns c_at[g]:c_at[g + 1]
    r_at = np.searchsorted(row_g, np.arange(n_groups + 1)).tolist()
    c_at = np.searchsorted(col_g, np.arange(n_groups + 1)).tolist()
    got_r, got_c = [_NONE], [_NONE]
    for g in range(n_groups):
        a, b, c, d = r_at[g], r_at[g + 1], c_at[g], c_at[g + 1]
        if a < b and c < d:
            r, c_ = assign_pairs(1.0 - sim[a:b, c:d], cost_limit)
            got_r.append(r + a)
            got_c.append(c_ + c)
    mr, mc = np.concatenate(got_r), np.concatenate(got_c)
    free_r, free_c = np.ones(len(rows), np.bool_), np.ones(len(cols), np.bool_)
    free_r[mr], free_c[mc] = False, False
    return rows.take(mr), cols.take(mc), rows[free_r], cols[free_c]


def update(state: TrackerState, boxes: npt.ArrayLike, scores: npt.ArrayLike,
           frame_t: float, config: ByteTrackConfig | None = None
           ) -> tuple[TrackerState, IntArray]:
    """Fold one frame's detections into the tracker state.

    Args:
        state: tracker state after the previous frame (:meth:`TrackerState.empty`
            before the first).
        boxes: (N, 4) detections as ``x1, y1, x2, y2`` (px).
        scores: (N,) detection confidences in [0, 1].
        frame_t: frame time (s), after the state's last one; the frames elapsed are
            ``round(dt * frame_rate)`` (for frame k of a sequence pass ``k / fps``).
        config: thresholds and buffer; defaults to :class:`ByteTrackConfig`.

    Returns:
        ``(new_state, track_ids)``: ``track_ids`` int64 (N,) is the id of the
        reported track each detection was assigned to, -1 where none (background,
        a track not yet confirmed, a dropped duplicate).

    Raises:
        InvalidInput: bad boxes, scores or frame time (naming the field).
        Conflict: ``frame_t`` is not after the state's last frame time.
    """
    states, ids = update_many([state], [boxes], [scores], frame_t, config)
    return states[0], ids[0]


def update_many(states: Sequence[TrackerState], boxes: Sequence[npt.ArrayLike],
                scores: Sequence[npt.ArrayLike], frame_t: float,
                config: ByteTrackConfig | None = None,
                ) -> tuple[list[TrackerState], list[IntArray]]:
    """:func:`update` of G independent trackers on one frame, in one vectorized pass.

    Tracker g folds in ``boxes[g]`` and ``scores[g]``; its tracks meet only its own
    detections (each tracker's block of each association is assigned on its own),
    its ids, frame count and buffer are its own; everything else (prediction, IoU,
    Kalman updates, births, duplicates) runs once over all trackers' tracks. The
    result is each tracker's :func:`update`, to the bit. pgg tracks a frame's labels
    this way: one call per frame instead of one per label and frame.

    Returns:
        ``(new_states, track_ids)``, one each per tracker, as :func:`update` returns.

    Raises:
        InvalidInput: bad boxes, scores or frame time, naming the field as
            :func:`update` does, tracker g's prefixed with ``[g]`` when there are
            several (``[1].boxes[3]``), or fewer box or score arrays than states.
        Conflict: ``frame_t`` is not after some tracker's last frame time.
    """
    cfg = config or _DEFAULT
    n_groups = len(states)
    if len(boxes) != n_groups or len(scores) != n_groups:
        raise InvalidInput("boxes", f"expected {n_groups} box and score arrays, one per "
                                    f"tracker, got {len(boxes)} and {len(scores)}")
    if n_groups == 0:
        return [], []
    if n_groups == 1:
        b, s = check_detections(boxes[0], scores[0])
        n_det_g = [len(b)]
    else:
        b, s, n_det_g = _check_groups(boxes, scores)
    t = float(frame_t)
    max_lost = cfg.max_time_lost
    steps_g = [_frames_elapsed(st, t, cfg) for st in states]
    frame_g = [int(st.frame) + k for st, k in zip(states, steps_g, strict=True)]
    n_tracks_g = [len(st.ids) for st in states]
    if n_groups == 1:
        (state,) = states
        x, P, score = state.x, state.P, state.score
        ids, start, end = state.ids, state.start_frame, state.end_frame
        tlen, status, active = state.tracklet_len, state.status, state.activated
        groups = None
        track_g = det_g = _NONE  # one tracker: no groups to tell apart
    else:
        x, P, score = (np.concatenate([st.x for st in states]),
                       np.concatenate([st.P for st in states]),
                       np.concatenate([st.score for st in states]))
        ids, start, end = (np.concatenate([st.ids for st in states]),
                           np.concatenate([st.start_frame for st in states]),
                           np.concatenate([st.end_frame for st in states]))
        tlen, status, active = (np.concatenate([st.tracklet_len for st in states]),
                                np.concatenate([st.status for st in states]),
                                np.concatenate([st.activated for st in states]))
        track_g = np.repeat(np.arange(n_groups), n_tracks_g)
        det_g = np.repeat(np.arange(n_groups), n_det_g)
        groups = (track_g, det_g)
    n_tracks, n_det = len(ids), len(b)
    # each track's tracker's frame: (K,), or the one tracker's as a number
    frame: IntArray | int = frame_g[0] if groups is None else np.array(frame_g)[track_g]

    # Two tables, one row per track, so that selecting, updating and dropping tracks
    # is one indexing operation each: floats = [packed Kalman row (20), score],
    # ints = [id, start, end, tracklet_len, status, activated]. Fresh arrays: the
    # input states stay untouched.
    floats = np.empty((n_tracks, kf.PACKED + 1))
    floats[:, :kf.PACKED] = kf.pack(x, P)
    floats[:, _SCORE] = score
    ints = np.empty((n_tracks, 6), np.int64)
    ints[:, _ID], ints[:, _START], ints[:, _END] = ids, start, end
    ints[:, _LEN], ints[:, _STATUS], ints[:, _ACTIVE] = tlen, status, active

    # a gap of several frames: a track unmatched for longer than the buffer would have
    # been removed on one of the frames in between (the reference removes after step 4)
    alive = (frame - ints[:, _END]) <= max_lost + 1
    lost = ints[:, _STATUS] == LOST
    tracked = ~lost
    activated = ints[:, _ACTIVE] == 1
    pool = (((tracked & activated) | lost) & alive).nonzero()[0]
    unconfirmed = (tracked & ~activated).nonzero()[0]
    if len(pool):
        # the reference predicts only confirmed and lost tracks (unconfirmed: one frame old)
        rows = floats[pool, :kf.PACKED]
        rows[lost[pool], 7] = 0.0  # a lost box keeps its size (the reference zeroes vh)
        # frames elapsed (1 when none is skipped), per tracker
        ahead = [min(k, max_lost + 1) for k in steps_g]
        for k in range(max(ahead)):
            if k < min(ahead):  # every tracker's tracks take this step
                rows = kf.predict_packed(rows)
            else:
                more = (np.array(ahead) > k)[track_g[pool]]
                rows[more] = kf.predict_packed(rows[more])
        floats[pool, :kf.PACKED] = rows

    high = (s > cfg.track_thresh).nonzero()[0]
    low = ((s > cfg.low_thresh) & (s <= cfg.track_thresh)).nonzero()[0]
    fused = s if cfg.fuse_score else None
    if n_tracks and n_det:
        # one IoU matrix (every track x every detection) serves the three stages
        iou = iou_matrix(kf.xyah_to_xyxy(floats), b)
        # 1. high detections vs confirmed + lost tracks
        t1, d1, u_pool, high_left = _match(iou, pool, high, fused, cfg.match_thresh, groups)
        # 2. low detections rescue the tracks left: tracked ones, and with
        #    ``rescue_lost`` lost ones too
        rest = u_pool if cfg.rescue_lost else u_pool[tracked[u_pool]]
        t2, d2, u_rest, _ = _match(iou, rest, low, None, cfg.second_match_thresh, groups)
        # 3. unconfirmed tracks vs the high detections left
        t3, d3, u_unconf, high_left = _match(iou, unconfirmed, high_left, fused,
                                             cfg.unconfirmed_match_thresh, groups)
        ti, di = np.concatenate([t1, t2, t3]), np.concatenate([d1, d2, d3])
    else:  # no tracks or no detections: nothing matches
        ti = di = _NONE
        u_rest, u_unconf, high_left = pool, unconfirmed, high
    if len(ti):
        floats[ti, :kf.PACKED] = kf.update_packed(floats[ti, :kf.PACKED],
                                                  kf.xyxy_to_xyah(b[di]))
        floats[ti, _SCORE] = s[di]
        matched = ints[ti]
        # a re-activated (lost) track restarts its tracklet length
        matched[:, _LEN] = np.where(tracked[ti], matched[:, _LEN] + 1, 0)
        matched[:, _END] = frame if isinstance(frame, int) else frame[ti]  # int: one tracker
        matched[:, _STATUS], matched[:, _ACTIVE] = TRACKED, 1
        ints[ti] = matched
    ints[u_rest[tracked[u_rest]], _STATUS] = LOST

    keep = alive | ~activated
    keep[u_unconf] = False
    keep &= ~((ints[:, _STATUS] == LOST) & (frame - ints[:, _END] > max_lost))

    # 4. births: each tracker numbers its new tracks on from its own next id
    born = high_left[s[high_left] >= cfg.det_thresh]
    n_born = len(born)
    next_g = [int(st.next_id) for st in states]
    born_count = [n_born]
    if n_born:
        new_f = np.empty((n_born, kf.PACKED + 1))
        new_f[:, :kf.PACKED] = kf.initiate_packed(kf.xyxy_to_xyah(b[born]))
        new_f[:, _SCORE] = s[born]
        new_i = np.empty((n_born, 6), np.int64)
        if groups is None:
            new_i[:, _ID] = np.arange(next_g[0], next_g[0] + n_born)
            born_frame: IntArray | int = frame
        else:
            born_g = det_g[born]
            counts = np.bincount(born_g, minlength=n_groups)
            born_count = counts.tolist()
            first = np.cumsum(counts) - counts  # born is sorted, so grouped by tracker
            new_i[:, _ID] = np.array(next_g)[born_g] + np.arange(n_born) - first[born_g]
            born_frame = np.array(frame_g)[born_g]
            track_g = np.concatenate([track_g, born_g])
        new_i[:, _START], new_i[:, _END] = born_frame, born_frame
        new_i[:, _LEN], new_i[:, _STATUS], new_i[:, _ACTIVE] = 0, TRACKED, born_frame == 1
        floats, ints = np.concatenate([floats, new_f]), np.concatenate([ints, new_i])
        keep = np.concatenate([keep, np.ones(n_born, np.bool_)])
    elif groups is not None:
        born_count = [0] * n_groups

    # 5. duplicates: a tracked and a lost track of one tracker on the same object;
    #    the younger goes
    is_tracked = ints[:, _STATUS] == TRACKED
    live_t = (keep & is_tracked).nonzero()[0]
    live_l = (keep & ~is_tracked).nonzero()[0]
    if len(live_t) and len(live_l):
        same = iou_matrix(kf.xyah_to_xyxy(floats[live_t]),
                          kf.xyah_to_xyxy(floats[live_l])) > cfg.duplicate_iou
        if groups is not None:
            same &= track_g[live_t][:, None] == track_g[live_l][None, :]
        p, q = np.nonzero(same)
        if len(p):
            p, q = live_t[p], live_l[q]
            older_tracked = ints[p, _START] < ints[q, _START]  # tracked for longer
            keep[q[older_tracked]] = False
            keep[p[~older_tracked]] = False

    track_ids = np.empty(n_det, np.int64)
    track_ids.fill(-1)
    if len(ti) or n_born:
        det_track = np.concatenate([ti, np.arange(n_tracks, n_tracks + n_born)])
        det_rows = np.concatenate([di, born])
        reported = keep[det_track] & is_tracked[det_track] & (ints[det_track, _ACTIVE] == 1)
        track_ids[det_rows[reported]] = ints[det_track[reported], _ID]

    floats, ints = floats[keep], ints[keep]
    bounds = [0, len(ints)]
    if groups is not None:
        track_g = track_g[keep]
        # each tracker's tracks in their order (its old ones, then its new ones), as
        # one contiguous block per tracker
        by_group = np.argsort(track_g, kind="stable")
        floats, ints = floats[by_group], ints[by_group]
        bounds = [0, *np.cumsum(np.bincount(track_g, minlength=n_groups)).tolist()]
    x, P = kf.unpack(floats[:, :kf.PACKED])
    out: list[TrackerState] = []
    for g in range(n_groups):
        lo, hi = bounds[g], bounds[g + 1]
        own = ints[lo:hi]
        out.append(TrackerState.trusted(
            ids=own[:, _ID].copy(), x=x[lo:hi], P=P[lo:hi],
            status=own[:, _STATUS].astype(np.uint8), activated=own[:, _ACTIVE] == 1,
            start_frame=own[:, _START].copy(), end_frame=own[:, _END].copy(),
            tracklet_len=own[:, _LEN].copy(), score=floats[lo:hi, _SCORE].copy(),
            frame=frame_g[g], next_id=next_g[g] + born_count[g], last_t_s=t))
    if groups is None:
        return out, [track_ids]
    det_bounds = [0, *itertools.accumulate(n_det_g)]
    return out, [track_ids[det_bounds[g]:det_bounds[g + 1]] for g in range(n_groups)]
