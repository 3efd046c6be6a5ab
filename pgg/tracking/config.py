"""Parameters of pgg's ByteTrack (:class:`ByteTrackConfig`).

Defaults follow ByteTrack (Zhang et al., ECCV 2022, ``yolox/tracker/byte_tracker.py``)
for non-MOT20 data, with the paper's MOT17 thresholds (high 0.6, new track 0.7; the
reference demo's 0.5 / 0.6 suit YOLOX scores) and one change of algorithm,
``rescue_lost``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pgg.errors import InvalidInput


@dataclass(frozen=True)
class ByteTrackConfig:
    """Thresholds and buffer of the two-stage association.

    Attributes:
        track_thresh: detections scoring above this are "high" and take part in the
            first association; those in ``(low_thresh, track_thresh]`` only in the
            second. Higher: fewer false tracks, more reliance on the rescue stage.
            0.6 (the paper's; also the ``trackers`` package's): with 0.5, detectors
            whose output is already cut at 0.5 (MOT public detections, pgg's HOG
            default at margin 0) leave the low-score stage empty and ByteTrack
            degenerates to SORT.
        low_thresh: detections at or below this are ignored (background).
        new_track_thresh: a high detection left unmatched starts a track only when it
            scores at least this; None means ``track_thresh + 0.1`` (the reference).
        match_thresh: first-stage cost limit on ``1 - IoU * score`` (with
            ``fuse_score``) or ``1 - IoU``; a pair costing more is never matched.
            Higher: matches across larger jumps, more identity swaps.
        second_match_thresh: cost limit (``1 - IoU``) of the low-score stage.
        unconfirmed_match_thresh: cost limit for tracks born on the previous frame.
        rescue_lost: let the low-score stage re-find lost tracks too, not only the
            tracked ones (the reference's choice). An object coming back out of an
            occlusion is often detected weakly first; matching that box (IoU >= 1 -
            ``second_match_thresh``) to its lost track keeps the id, instead of a new
            track being started a few frames later. Off: the reference behaviour.
        fuse_score: weight the first-stage and unconfirmed IoU by detection score.
        track_buffer: frames (at 30 fps) a lost track is kept for recovery.
        frame_rate: camera frame rate (Hz). Frame times are turned into frame counts
            with it, and the buffer scales as ``frame_rate / 30 * track_buffer``
            frames, so a lost track survives the same ~1 s at any rate.
        duplicate_iou: a tracked and a lost track overlapping more than this are
            duplicates; the younger is dropped.
    """

    track_thresh: float = 0.6
    low_thresh: float = 0.1
    new_track_thresh: float | None = None
    match_thresh: float = 0.8
    second_match_thresh: float = 0.5
    unconfirmed_match_thresh: float = 0.7
    fuse_score: bool = True
    rescue_lost: bool = True
    track_buffer: int = 30
    frame_rate: float = 30.0
    duplicate_iou: float = 0.85

    def __post_init__(self) -> None:
        unit = ("track_thresh", "low_thresh", "match_thresh", "second_match_thresh",
                "unconfirmed_match_thresh", "duplicate_iou")
        for name in unit:
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise InvalidInput(name, f"must be a number in [0, 1], got {value!r}")
        if self.low_thresh >= self.track_thresh:
            raise InvalidInput("low_thresh", f"must be below track_thresh={self.track_thresh}, "
                                             f"got {self.low_thresh!r}")
        if self.new_track_thresh is not None and not (
                math.isfinite(self.new_track_thresh) and 0.0 <= self.new_track_thresh <= 1.0):
            raise InvalidInput("new_track_thresh", "must be None or a number in [0, 1], "
                                                   f"got {self.new_track_thresh!r}")
        if not (math.isfinite(self.frame_rate) and self.frame_rate > 0.0):
            raise InvalidInput("frame_rate", f"must be a finite number > 0, got "
                                             f"{self.frame_rate!r}")
        if self.track_buffer < 0:
            raise InvalidInput("track_buffer", f"must be >= 0, got {self.track_buffer!r}")

    @property
    def det_thresh(self) -> float:
        """Minimum score of a detection that starts a new track."""
        if self.new_track_thresh is not None:
            return self.new_track_thresh
        return self.track_thresh + 0.1

    @property
    def max_time_lost(self) -> int:
        """Frames a lost track is kept (the reference's ``buffer_size``)."""
        return int(self.frame_rate / 30.0 * self.track_buffer)
