"""Tracking glue of window grounding: pgg's ByteTrack ids and the state keys a window touches.

:func:`track_window` gives the detections that arrive without ``track_id`` the
ids of pgg's ByteTrack (one tracker per label, its state kept with the
recording); :func:`touched_tracks` and :func:`tracker_tracks` name the records
that grounding a window reads and writes, so that a state store loads only those.
"""

from __future__ import annotations

from pgg.errors import Conflict, InvalidInput
from pgg.grounding.recording import (
    GALLERY,
    ROBOT_PATH_TRACK,
    STATEFUL,
    TRACK_PREFIX,
    TRACKER_PREFIX,
    GroundingConfig,
    RecordingState,
)
from pgg.schemas import Detection, Frame, Window
from pgg.tracking import ByteTrackConfig, TrackerState
from pgg.tracking import update_many as bytetrack_update_many


def untracked_labels(window: Window) -> list[str]:
    """Labels with at least one detection that arrived without a ``track_id``."""
    return sorted({d.label for f in window.frames for d in f.detections if d.track_id is None})


def _scan(window: Window) -> tuple[set[str], set[str], bool]:
    """One pass over the detections (a gateway makes it per request): the state keys
    of the tracked detections of stateful labels, the labels of id-less detections
    and whether any is a person."""
    keys: set[str] = set()
    untracked: set[str] = set()
    person = False
    for frame in window.frames:
        for d in frame.detections:
            label, track = d.label, d.track_id
            if track is None:
                untracked.add(label)
            elif label in STATEFUL:
                keys.add(f"{label}:{track}")
            if label == "person":
                person = True
    return keys, untracked, person


def track_window(window: Window, trackers: dict[str, TrackerState],
                 config: ByteTrackConfig | None) -> tuple[Window, dict[str, TrackerState], int]:
    """Give detections without ``track_id`` the ids of pgg's ByteTrack (one per label).

    Each label's tracker folds in the window's frames in time order (the labels of
    a frame in one :func:`pgg.tracking.bytetrack.update_many` call); a detection
    gets ``"pgg-<id>"`` of the confirmed track it joined. Detections the tracker
    does not report (a track's first frame before confirmation, low-score
    background) are dropped and counted. Detections that came with ids pass
    unchanged. With ``config`` None nothing changes.

    Returns:
        ``(window, trackers, dropped)``: the window with ids filled in, the new
        tracker states (only labels that were tracked change) and the count of
        dropped detections.

    Raises:
        InvalidInput: a frame time not after the tracker's last one (naming
            ``frames[i].t_s``): the recording's clock went backwards.
    """
    labels = untracked_labels(window)
    if config is None or not labels:
        return window, trackers, 0
    out = dict(trackers)
    for label in labels:
        out.setdefault(label, TrackerState.empty())
    ids: dict[tuple[int, int], str | None] = {}
    for f, frame in enumerate(window.frames):
        # this frame's id-less detections by label: one joint update of those labels'
        # trackers (bytetrack.update_many: each label's update, in one pass)
        rows_of: dict[str, list[int]] = {}
        for d, det in enumerate(frame.detections):
            if det.track_id is None:
                rows_of.setdefault(det.label, []).append(d)
        step: list[str] = []
        for label in sorted(rows_of):
            last = out[label].last_t_s
            if last is not None and frame.t_s <= last:
                if f > 0 and frame.t_s == window.frames[f - 1].t_s:
                    ids.update(dict.fromkeys(((f, d) for d in rows_of[label]), None))
                    continue  # a second image at the same instant: nothing to track
                raise InvalidInput(f"frames[{f}].t_s", f"{frame.t_s} s is not after the "
                                   f"tracker's last frame at {last} s "
                                   "(the recording's clock must not go backwards)")
            step.append(label)
        if not step:
            continue
        seen = frame.detections
        try:
            states, assigned = bytetrack_update_many(
                [out[label] for label in step],
                [[seen[d].bbox_xyxy_px for d in rows_of[label]] for label in step],
                [[seen[d].score for d in rows_of[label]] for label in step],
                frame.t_s, config)
        except Conflict as exc:  # defensive: the time check above runs first
            raise InvalidInput(f"frames[{f}].t_s", exc.message) from exc
        for label, state, got in zip(step, states, assigned, strict=True):
            out[label] = state
            for d, tid in zip(rows_of[label], got.tolist(), strict=True):
                ids[(f, d)] = f"{TRACK_PREFIX}{tid}" if tid >= 0 else None
    frames: list[Frame] = []
    dropped = 0
    for f, frame in enumerate(window.frames):
        dets: list[Detection] = []
        for d, det in enumerate(frame.detections):
            if det.track_id is not None:
                dets.append(det)
                continue
            tid = ids.get((f, d))
            if tid is None:
                dropped += 1
            else:
                dets.append(det.model_copy(update={"track_id": tid}))
        frames.append(frame.model_copy(update={"detections": dets}))
    return window.model_copy(update={"frames": frames}), out, dropped


def touched_tracks(window: Window, config: GroundingConfig | None = None) -> list[str]:
    """State keys (``"<label>:<track_id>"``) that grounding ``window`` reads and writes.

    With tracking on, the trackers of labels with id-less detections are read
    too; the tracks they may continue are known only from those trackers
    (:func:`tracker_tracks`). With tracking off, id-less detections are
    one-window tracks and need no stored state.
    """
    cfg = config or GroundingConfig()
    names, untracked, person = _scan(window)
    if cfg.tracking is not None:
        names.update(f"{TRACKER_PREFIX}{label}" for label in untracked)
    if person:
        names.add(GALLERY)
    if cfg.association.own_path:
        names.add(f"path:{ROBOT_PATH_TRACK}")
    return sorted(names)


def tracker_tracks(window: Window, state: RecordingState,
                   config: GroundingConfig | None = None) -> list[str]:
    """State keys of the tracks that the stored trackers may assign in ``window``.

    Once the trackers of :func:`touched_tracks` are read, these are the other
    records to read: every live track of a label the window tracks.
    """
    cfg = config or GroundingConfig()
    if cfg.tracking is None:
        return []
    names: list[str] = []
    for label in untracked_labels(window):
        tracker = state.trackers.get(label)
        if tracker is not None and label in STATEFUL:
            names.extend(f"{label}:{TRACK_PREFIX}{i}" for i in tracker.ids.tolist())
    return sorted(names)
