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

import math

import numpy as np
import numpy.typing as npt

from pgg.errors import Conflict, InvalidInput
from pgg.tracking import box_kalman as kf
from pgg.tracking.config import ByteTrackConfig
from pgg.tracking.matching import assign, iou_matrix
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
    # a few reductions for valid input (NaN or inf makes the sum non-finite, NaN
    # fails every comparison); the bad row is looked up only when one fails
    if len(b) == 0 or (math.isfinite(b.sum()) and (b[:, 2:] > b[:, :2]).all()
                       and s.min() >= 0.0 and s.max() <= 1.0):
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
           cost_limit: float) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Assign tracks ``rows`` to detections ``cols`` on ``1 - IoU`` (``1 - IoU * score``
    when ``det_scores`` is given: the reference's ``fuse_score``).

    Returns:
        ``(matched tracks, their detections, unmatched tracks, unmatched detections)``
        as indices into the full track and detection arrays.
    """
    if len(rows) == 0 or len(cols) == 0:
        return _NONE, _NONE, rows, cols
    sim = iou.take(rows, 0).take(cols, 1)
    if det_scores is not None:
        sim *= det_scores.take(cols)
    r, c, u_r, u_c = assign(1.0 - sim, cost_limit)
    return rows.take(r), cols.take(c), rows.take(u_r), cols.take(u_c)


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
    cfg = config or _DEFAULT
    b, s = check_detections(boxes, scores)
    t = float(frame_t)
    steps = _frames_elapsed(state, t, cfg)
    frame = state.frame + steps
    max_lost = cfg.max_time_lost
    n_tracks, n_det = len(state.ids), len(b)

    # Two tables, one row per track, so that selecting, updating and dropping tracks
    # is one indexing operation each: floats = [packed Kalman row (20), score],
    # ints = [id, start, end, tracklet_len, status, activated]. Fresh arrays: the
    # input state stays untouched.
    floats = np.empty((n_tracks, kf.PACKED + 1))
    floats[:, :kf.PACKED] = kf.pack(state.x, state.P)
    floats[:, _SCORE] = state.score
    ints = np.empty((n_tracks, 6), np.int64)
    ints[:, _ID], ints[:, _START], ints[:, _END] = state.ids, state.start_frame, state.end_frame
    ints[:, _LEN], ints[:, _STATUS], ints[:, _ACTIVE] = (state.tracklet_len, state.status,
                                                         state.activated)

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
        for _ in range(min(steps, max_lost + 1)):  # frames elapsed, 1 when none is skipped
            rows = kf.predict_packed(rows)
        floats[pool, :kf.PACKED] = rows

    high = (s > cfg.track_thresh).nonzero()[0]
    low = ((s > cfg.low_thresh) & (s <= cfg.track_thresh)).nonzero()[0]
    fused = s if cfg.fuse_score else None
    if n_tracks and n_det:
        # one IoU matrix (every track x every detection) serves the three stages
        iou = iou_matrix(kf.xyah_to_xyxy(floats), b)
        # 1. high detections vs confirmed + lost tracks
        t1, d1, u_pool, high_left = _match(iou, pool, high, fused, cfg.match_thresh)
        # 2. low detections rescue the tracks left: tracked ones, and with
        #    ``rescue_lost`` lost ones too
        rest = u_pool if cfg.rescue_lost else u_pool[tracked[u_pool]]
        t2, d2, u_rest, _ = _match(iou, rest, low, None, cfg.second_match_thresh)
        # 3. unconfirmed tracks vs the high detections left
        t3, d3, u_unconf, high_left = _match(iou, unconfirmed, high_left, fused,
                                             cfg.unconfirmed_match_thresh)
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
        matched[:, _END], matched[:, _STATUS], matched[:, _ACTIVE] = frame, TRACKED, 1
        ints[ti] = matched
    ints[u_rest[tracked[u_rest]], _STATUS] = LOST

    keep = alive | ~activated
    keep[u_unconf] = False
    keep &= ~((ints[:, _STATUS] == LOST) & (frame - ints[:, _END] > max_lost))

    # 4. births
    born = high_left[s[high_left] >= cfg.det_thresh]
    n_born = len(born)
    if n_born:
        new_f = np.empty((n_born, kf.PACKED + 1))
        new_f[:, :kf.PACKED] = kf.initiate_packed(kf.xyxy_to_xyah(b[born]))
        new_f[:, _SCORE] = s[born]
        new_i = np.empty((n_born, 6), np.int64)
        new_i[:, _ID] = np.arange(state.next_id, state.next_id + n_born)
        new_i[:, _START:_LEN] = frame
        new_i[:, _LEN], new_i[:, _STATUS], new_i[:, _ACTIVE] = 0, TRACKED, frame == 1
        floats, ints = np.concatenate([floats, new_f]), np.concatenate([ints, new_i])
        keep = np.concatenate([keep, np.ones(n_born, np.bool_)])

    # 5. duplicates: a tracked and a lost track on the same object; the younger goes
    is_tracked = ints[:, _STATUS] == TRACKED
    live_t = (keep & is_tracked).nonzero()[0]
    live_l = (keep & ~is_tracked).nonzero()[0]
    if len(live_t) and len(live_l):
        p, q = np.nonzero(iou_matrix(kf.xyah_to_xyxy(floats[live_t]),
                                     kf.xyah_to_xyxy(floats[live_l])) > cfg.duplicate_iou)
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
    x, P = kf.unpack(floats[:, :kf.PACKED])
    new_state = TrackerState.trusted(
        ids=ints[:, _ID].copy(), x=x, P=P, status=ints[:, _STATUS].astype(np.uint8),
        activated=ints[:, _ACTIVE] == 1, start_frame=ints[:, _START].copy(),
        end_frame=ints[:, _END].copy(), tracklet_len=ints[:, _LEN].copy(),
        score=floats[:, _SCORE].copy(), frame=frame, next_id=state.next_id + n_born,
        last_t_s=t)
    return new_state, track_ids
