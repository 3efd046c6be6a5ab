"""ByteTrack (Zhang et al., ECCV 2022), pgg's own implementation, state in, state out.

One call of :func:`update` is one frame of the reference ``BYTETracker.update``:

1. every confirmed or lost track is predicted to this frame (Kalman, constant
   velocity on ``cx, cy, a, h``);
2. high-score detections (``> track_thresh``) are matched to those tracks by IoU
   (fused with the score), optimal assignment under a cost limit;
3. low-score detections (``(low_thresh, track_thresh)``) rescue the still
   unmatched *tracked* tracks; tracked tracks left over become lost;
4. tracks born on the previous frame (unconfirmed) take the remaining high
   detections or are removed;
5. high detections still left (``>= det_thresh``) start tracks; lost tracks older
   than the buffer are removed; a tracked and a lost track that overlap are
   duplicates and the younger goes.

Each stage is vectorized over tracks and detections (one IoU matrix, one
:func:`scipy.optimize.linear_sum_assignment`, one batched Kalman update).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from pgg.errors import Conflict, InvalidInput
from pgg.tracking import box_kalman as kf
from pgg.tracking.config import ByteTrackConfig
from pgg.tracking.matching import iou_matrix, linear_assignment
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
    bad = ~np.isfinite(b).all(axis=1)
    if bad.any():
        raise InvalidInput(f"boxes[{_first_bad(bad)}]", "must be finite")
    bad = (b[:, 2] <= b[:, 0]) | (b[:, 3] <= b[:, 1])
    if bad.any():
        i = _first_bad(bad)
        raise InvalidInput(f"boxes[{i}]", f"need x2 > x1 and y2 > y1, got {b[i].tolist()}")
    bad = ~(np.isfinite(s) & (s >= 0.0) & (s <= 1.0))
    if bad.any():
        i = _first_bad(bad)
        raise InvalidInput(f"scores[{i}]", f"must be in [0, 1], got {s[i]!r}")
    return b, s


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


def _cost(track_boxes: FloatArray, det_boxes: FloatArray, det_scores: FloatArray,
          fuse: bool) -> FloatArray:
    """``1 - IoU``, or ``1 - IoU * score`` when ``fuse`` (the reference's ``fuse_score``)."""
    iou = iou_matrix(track_boxes, det_boxes)
    if fuse:
        iou = iou * det_scores[None, :]
    out: FloatArray = 1.0 - iou
    return out


def _predict(x: FloatArray, P: FloatArray, lost: BoolArray, steps: int
             ) -> tuple[FloatArray, FloatArray]:
    for _ in range(steps):  # steps is frames elapsed (1 when every frame is given)
        x = x.copy()
        x[lost, 7] = 0.0  # a lost box keeps its size (the reference zeroes vh)
        x, P = kf.predict(x, P)
    return x, P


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
    cfg = config or ByteTrackConfig()
    b, s = check_detections(boxes, scores)
    t = float(frame_t)
    steps = _frames_elapsed(state, t, cfg)
    frame = state.frame + steps

    x, P = state.x.copy(), state.P.copy()
    status, activated = state.status.copy(), state.activated.copy()
    end, tl, score = state.end_frame.copy(), state.tracklet_len.copy(), state.score.copy()
    n_tracks = len(state)

    # a gap of several frames: a track unmatched for longer than the buffer would have
    # been removed on one of the frames in between (the reference removes after step 4)
    alive = (frame - end) <= cfg.max_time_lost + 1
    tracked = status == TRACKED
    pool = np.flatnonzero(((tracked & activated) | (status == LOST)) & alive)
    unconfirmed = np.flatnonzero(tracked & ~activated)
    # the reference predicts only confirmed and lost tracks (unconfirmed: one frame old)
    x[pool], P[pool] = _predict(x[pool], P[pool], status[pool] == LOST,
                                min(steps, cfg.max_time_lost + 1))
    track_boxes = kf.xyah_to_xyxy(x[:, :4])

    high = np.flatnonzero(s > cfg.track_thresh)
    low = np.flatnonzero((s > cfg.low_thresh) & (s < cfg.track_thresh))

    # 1. high detections vs confirmed + lost tracks
    m1, u_pool, u_high = linear_assignment(
        _cost(track_boxes[pool], b[high], s[high], cfg.fuse_score), cfg.match_thresh)
    # 2. low detections rescue tracked tracks left unmatched
    rest = pool[u_pool]
    rest = rest[status[rest] == TRACKED]
    m2, u_rest, _ = linear_assignment(
        _cost(track_boxes[rest], b[low], s[low], False), cfg.second_match_thresh)
    # 3. unconfirmed tracks vs the high detections left
    high_left = high[u_high]
    m3, u_unconf, u_new = linear_assignment(
        _cost(track_boxes[unconfirmed], b[high_left], s[high_left], cfg.fuse_score),
        cfg.unconfirmed_match_thresh)

    ti = np.concatenate([pool[m1[:, 0]], rest[m2[:, 0]], unconfirmed[m3[:, 0]]])
    di = np.concatenate([high[m1[:, 1]], low[m2[:, 1]], high_left[m3[:, 1]]])
    x[ti], P[ti] = kf.update(x[ti], P[ti], kf.xyxy_to_xyah(b[di]))
    tl[ti] = np.where(status[ti] == TRACKED, tl[ti] + 1, 0)  # re-activation restarts it
    status[ti], activated[ti], end[ti], score[ti] = TRACKED, True, frame, s[di]
    status[rest[u_rest]] = LOST

    keep = alive | ~activated
    keep[unconfirmed[u_unconf]] = False
    keep &= ~((status == LOST) & (frame - end > cfg.max_time_lost))

    # 4. births
    born = high_left[u_new]
    born = born[s[born] >= cfg.det_thresh]
    bx, bP = kf.initiate(kf.xyxy_to_xyah(b[born]))
    n_born = len(born)
    ids = np.concatenate([state.ids, np.arange(state.next_id, state.next_id + n_born,
                                               dtype=np.int64)])
    x, P = np.concatenate([x, bx]), np.concatenate([P, bP])
    status = np.concatenate([status, np.full(n_born, TRACKED, np.uint8)])
    activated = np.concatenate([activated, np.full(n_born, frame == 1)])
    start = np.concatenate([state.start_frame, np.full(n_born, frame, np.int64)])
    end = np.concatenate([end, np.full(n_born, frame, np.int64)])
    tl = np.concatenate([tl, np.zeros(n_born, np.int64)])
    score = np.concatenate([score, s[born]])
    keep = np.concatenate([keep, np.ones(n_born, np.bool_)])

    # 5. duplicates: a tracked and a lost track on the same object; the younger goes
    live_t = np.flatnonzero(keep & (status == TRACKED))
    live_l = np.flatnonzero(keep & (status == LOST))
    boxes_now = kf.xyah_to_xyxy(x[:, :4])
    p, q = np.nonzero(iou_matrix(boxes_now[live_t], boxes_now[live_l]) > cfg.duplicate_iou)
    p, q = live_t[p], live_l[q]
    older_tracked = (frame - start[p]) > (frame - start[q])
    keep[q[older_tracked]] = False
    keep[p[~older_tracked]] = False

    det_track = np.full(len(b), -1, np.int64)
    det_track[di] = ti
    det_track[born] = np.arange(n_tracks, n_tracks + n_born)
    assigned = det_track >= 0
    reported = keep & (status == TRACKED) & activated
    ok = np.zeros(len(b), np.bool_)
    ok[assigned] = reported[det_track[assigned]]
    track_ids = np.where(ok, ids[np.where(assigned, det_track, 0)] if len(ids) else -1, -1)

    P = 0.5 * (P + P.transpose(0, 2, 1))  # exactly symmetric, so to_bytes keeps every bit
    new_state = TrackerState.trusted(
        ids=ids[keep], x=x[keep], P=P[keep], status=status[keep], activated=activated[keep],
        start_frame=start[keep], end_frame=end[keep], tracklet_len=tl[keep],
        score=score[keep], frame=frame, next_id=state.next_id + n_born, last_t_s=t)
    return new_state, track_ids.astype(np.int64)
