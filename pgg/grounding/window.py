"""Ground one robot window: detections in, facts about OSM elements and persons out.

This composes the core: poses and detections of a :class:`pgg.schemas.Window`
are projected into the map's ENU frame (:mod:`pgg.geo`), building and path
tracks update their association beliefs against the map (:mod:`pgg.osm`,
:mod:`pgg.grounding.osm_link`), the robot's own positions update the "path
under the robot" track, and person tracks run the constant-velocity Kalman
filter. State in, state out: :class:`RecordingState` holds every track's
record between windows and is what a state store keeps.

The window's phases (prepare: track, check, project; associate; finish:
persons, counts, facts) live here; the configuration, state and result types in
:mod:`pgg.grounding.recording`, the tracking glue and state keys in
:mod:`pgg.grounding.window_tracking`, fact building and :func:`finalize` in
:mod:`pgg.grounding.facts`. Their names are re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from itertools import chain
from typing import Literal

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo import (
    CameraModel,
    Rigid,
    bearing_interval,
    camera_rig,
    check_bboxes,
    project_pixels,
)
from pgg.geo.rotations import rpy_to_matrix
from pgg.grounding.belief import TrackBelief
from pgg.grounding.counts import count_tracks
from pgg.grounding.exclusion import covisible_pairs, exclude
from pgg.grounding.facts import EVIDENCE_TOP, distance_bearing, facts_for, finalize
from pgg.grounding.observations import Observations, not_spd
from pgg.grounding.osm_link import associate, own_path_updates
from pgg.grounding.persons import PersonTrack, in_frame, update_persons
from pgg.grounding.recording import (
    GALLERY,
    ROBOT_PATH_TRACK,
    STATEFUL,
    TRACK_PREFIX,
    TRACKER_PREFIX,
    GroundingConfig,
    RecordingState,
    WindowResult,
)
from pgg.grounding.reid import Gallery, assign_many
from pgg.grounding.window_tracking import (
    touched_tracks,
    track_window,
    tracker_tracks,
    untracked_labels,
)
from pgg.osm.map import OsmMap
from pgg.schemas import FRAME_TIME_SLACK_S, LABELS, CameraInfo, Window

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class _Flat:
    """All detections of a window as parallel arrays (D rows)."""

    label: list[str]
    track: list[str]
    frame: npt.NDArray[np.int64]
    bbox: FloatArray
    depth: FloatArray  # NaN where the detection has no depth
    depth_sigma: FloatArray  # NaN where the depth model applies
    embedding: list[list[float] | None]
    point: FloatArray  # (D, 2) pixel projected: point_px, else the bbox centre


def _flatten(window: Window) -> _Flat:
    frames = window.frames
    dets = [det for fr in frames for det in fr.detections]
    wid = window.window_id
    track = [det.track_id or f"{wid}#{f}.{d}"
             for f, fr in enumerate(frames) for d, det in enumerate(fr.detections)]
    frame = np.repeat(np.arange(len(frames), dtype=np.int64),
                      [len(fr.detections) for fr in frames])
    # numpy reads one flat run of floats ~1.6x faster than a list of 4-tuples
    bbox = np.fromiter(chain.from_iterable([det.bbox_xyxy_px for det in dets]), np.float64,
                       4 * len(dets)).reshape(-1, 4)
    # None becomes NaN in a float64 array; the depth sigma is mostly None, which numpy
    # converts slower than a NaN given
    depth = np.array([det.depth_m for det in dets], np.float64)
    sigma = np.array([math.nan if det.depth_sigma_m is None else det.depth_sigma_m
                      for det in dets], np.float64)
    point = np.column_stack([(bbox[:, 0] + bbox[:, 2]) / 2, (bbox[:, 1] + bbox[:, 3]) / 2])
    given = [i for i, det in enumerate(dets) if det.point_px is not None]
    if given:
        point[given] = [dets[i].point_px for i in given]
    return _Flat([det.label for det in dets], track, frame, bbox, depth, sigma,
                 [det.embedding for det in dets], point)


def ground_window(osm_map: OsmMap, window: Window, state: RecordingState,
                  config: GroundingConfig | None = None) -> tuple[WindowResult, RecordingState]:
    """Fold one window into the recording's state and return its facts.

    Detections without depth are skipped and counted (``skipped['no_depth']``), and so
    are building and path detections of frames off the map (``skipped['off_map']``,
    ``config.off_map_margin_m``); a window whose frames hold more pairs of
    simultaneous building (path) tracks than the exclusion takes
    (:data:`pgg.grounding.exclusion.MAX_COVISIBLE_PAIRS` distinct pairs) is grounded
    without it, its tracks counted (``skipped['building_tracks_without_exclusion']``);
    detections without ``track_id`` are tracked first (:func:`track_window`;
    with ``config.tracking`` None each is its own one-frame track).

    Raises:
        InvalidInput: a bbox entirely outside the image (naming
            ``frames[i].detections[j].bbox_xyxy_px``) or other bad geometry.
    """
    cfg = config or GroundingConfig()
    work = _prepare(osm_map, window, state, cfg)
    _associate_all(osm_map, [work], cfg)
    return _finish(osm_map, work, cfg)


def check_clock(window: Window, state: RecordingState) -> None:
    """Refuse a window that starts before the recording's last applied frame.

    Each observation counts once in the beliefs and the person tracks, in time
    order; a window from the past (a robot's clock reset, a replay of an older
    window under a new ``window_id``, windows that overlap) would be folded in
    twice or out of order and skipped by the person filters. A shared boundary
    frame (the same time, within :data:`~pgg.schemas.FRAME_TIME_SLACK_S`) is allowed.

    Raises:
        InvalidInput: ``frames[0].t_s``, naming the last applied frame's time.
    """
    if state.t_last_s is None:
        return
    t0 = window.frames[0].t_s
    if t0 < state.t_last_s - FRAME_TIME_SLACK_S:
        raise InvalidInput("frames[0].t_s",
                           f"{t0} s precedes the recording's last applied frame at "
                           f"{state.t_last_s} s (after {state.windows_applied} windows): the "
                           "recording's clock must not go backwards and its windows must "
                           "not overlap (a robot with several cameras sends each camera's "
                           "windows as a recording of its own)")


def ground_windows(osm_map: OsmMap, items: Sequence[tuple[Window, RecordingState]],
                   config: GroundingConfig | None = None,
                   ) -> list[tuple[WindowResult, RecordingState] | Exception]:
    """:func:`ground_window` of several windows (of any recordings) at once.

    Each window is tracked and checked on its own, and the windows of one camera
    are projected together (:func:`_prepare_group`); then the building, path and
    own-path association of all of them runs as one vectorized update (the per-call
    cost of the candidate queries, visibility tests and belief updates is most of a
    window's), then each window's persons, counts and facts.
    The results are those of :func:`ground_window` on each window, to the bit:
    every step of the association is per observation or per track, and its
    reductions keep each track's order (a test checks it).

    Two windows of one recording are grounded independently, each from the
    state it comes with (as two concurrent :func:`ground_window` calls would be).

    Returns:
        Per item, its ``(result, new state)``, or the exception
        :func:`ground_window` raises for it: a :class:`PggError` for bad input,
        anything else a bug, returned all the same so that it fails its own
        caller only. One window's error costs the others nothing; should the
        joint association itself fail, each window is grounded alone.
    """
    cfg = config or GroundingConfig()
    out: list[tuple[WindowResult, RecordingState] | Exception | None] = [None] * len(items)
    works: list[tuple[int, _Work]] = []
    for i, work in enumerate(_prepare_all(osm_map, items, cfg)):
        if isinstance(work, Exception):
            out[i] = work
        else:
            works.append((i, work))
    try:
        _associate_all(osm_map, [w for _, w in works], cfg)
    except Exception:
        # Not expected (the inputs were checked when prepared); each window on its
        # own then says which one it was.
        for i, _ in works:
            try:
                out[i] = ground_window(osm_map, *items[i], cfg)
            except Exception as exc:
                out[i] = exc
        return [r for r in out if r is not None]
    for i, work in works:
        try:
            out[i] = _finish(osm_map, work, cfg)
        except Exception as exc:
            out[i] = exc
    return [r for r in out if r is not None]


@dataclass
class _Work:
    """One window between the phases of :func:`ground_windows`.

    ``labels`` ... ``heights`` are per kept detection (those with a depth), or
    empty/None when the window has none.
    """

    window: Window
    state: RecordingState
    t_f: FloatArray
    rot_f: FloatArray
    pos_f: FloatArray
    sig_pos_f: FloatArray
    on_map_f: npt.NDArray[np.bool_]  # frames whose robot the map can see (off_map_margin_m)
    flat: _Flat
    skipped: dict[str, int]
    beliefs: dict[str, TrackBelief]
    persons: dict[str, PersonTrack]
    touched: dict[str, str] = field(default_factory=dict)
    keep: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    labels: list[str] = field(default_factory=list)
    tracks: list[str] = field(default_factory=list)
    t_obs: FloatArray = field(default_factory=lambda: np.zeros(0))
    point: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    cov: FloatArray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    cam: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    az: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    heights: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))


def _prepare(osm_map: OsmMap, window: Window, state: RecordingState,
             cfg: GroundingConfig) -> _Work:
    """Track, check and project one window's detections (everything before association)."""
    return _prepare_group(osm_map, [(window, state)], cfg)[0]


def _prepare_all(osm_map: OsmMap, items: Sequence[tuple[Window, RecordingState]],
                 cfg: GroundingConfig) -> list[_Work | Exception]:
    """:func:`_prepare` of each item, or the exception it raises for it.

    The windows of one camera are prepared together (:func:`_prepare_group`); should
    that raise, each of them is prepared alone, so that the error is its window's only.
    """
    out: list[_Work | Exception | None] = [None] * len(items)
    by_camera: dict[CameraInfo, list[int]] = {}
    for i, (window, _) in enumerate(items):
        by_camera.setdefault(window.camera, []).append(i)
    for members in by_camera.values():
        try:
            works: Sequence[_Work | Exception] = _prepare_group(
                osm_map, [items[i] for i in members], cfg)
        except Exception as exc:
            if len(members) == 1:  # a lone window's error is its own: no second try
                works = [exc]
            else:
                works = [_prepare_or_error(osm_map, items[i], cfg) for i in members]
        for i, work in zip(members, works, strict=True):
            out[i] = work
    return [w for w in out if w is not None]


def _prepare_or_error(osm_map: OsmMap, item: tuple[Window, RecordingState],
                      cfg: GroundingConfig) -> _Work | Exception:
    try:
        return _prepare(osm_map, *item, cfg)
    except Exception as exc:  # this window's, whatever it is
        return exc


def _prepare_group(osm_map: OsmMap, items: Sequence[tuple[Window, RecordingState]],
                   cfg: GroundingConfig) -> list[_Work]:
    """:func:`_prepare` of windows that share one camera.

    Each window is tracked, flattened and checked on its own; the arithmetic on poses
    and detections (attitudes, map positions, projection, bearings, heights) runs
    once over the rows of all of them. Every step of it is row by row, so each
    window's arrays are the ones it gets alone, to the bit (a test checks it), and
    are copied out, so that a window's state holds no view of another's.

    Raises:
        PggError: the first window's error, in order (bad input, a clock that went
            backwards); anything else a bug.
    """
    tracked = []
    for window, state in items:
        check_clock(window, state)
        window, trackers, unconfirmed = track_window(window, state.trackers, cfg.tracking)
        tracked.append((window, replace(state, trackers=trackers), unconfirmed))
    camera, mount = camera_rig(tracked[0][0].camera)
    frames = [f for window, _, _ in tracked for f in window.frames]
    t_f = np.array([f.t_s for f in frames])
    lat_f, lon_f = [f.pose.lat_deg for f in frames], [f.pose.lon_deg for f in frames]
    # The attitude is the INS's, in the East-North-Up axes where the robot stands
    # (level_f); the map frame's axes are turned against them away from its origin.
    level_f = rpy_to_matrix([f.pose.roll_rad for f in frames],
                            [f.pose.pitch_rad for f in frames], [f.pose.yaw_rad for f in frames])
    axes_f = osm_map.frame.from_local_axes(lat_f, lon_f)
    rot_f = axes_f @ level_f
    up_f = axes_f[:, :, 2]  # the local vertical, in map axes
    pos_f = osm_map.frame.from_geodetic(lat_f, lon_f, [f.pose.alt_m for f in frames])
    sig_pos_f = np.array([f.pose.sigma_pos_m for f in frames])
    sig_yaw_f = np.array([f.pose.sigma_yaw_rad for f in frames])
    on_map_f = ~osm_map.outside(pos_f, cfg.off_map_margin_m)
    # person tracks of another map's frame (the map was replaced) come over to this one
    origin = osm_map.frame.origin
    works: list[_Work] = []
    kept: list[tuple[_Work, npt.NDArray[np.int64], npt.NDArray[np.int64]]] = []
    first = 0  # the window's first frame in the frame arrays
    for window, state, unconfirmed in tracked:
        own = slice(first, first + len(window.frames))
        flat = _flatten(window)
        skipped = {"no_depth": int(np.isnan(flat.depth).sum())}
        if unconfirmed:
            skipped["unconfirmed_track"] = unconfirmed
        persons = {name: in_frame(track, origin) for name, track in state.persons.items()}
        work = _Work(window, state, t_f[own].copy(), rot_f[own].copy(), pos_f[own].copy(),
                     sig_pos_f[own].copy(), on_map_f[own].copy(), flat, skipped,
                     dict(state.beliefs), persons)
        works.append(work)
        if len(flat.label):
            _check_boxes(flat, camera)
            mapped = np.array([lab in ("building", "path") for lab in flat.label], dtype=bool)
            off_map = mapped & ~work.on_map_f[flat.frame]
            off_map &= ~np.isnan(flat.depth)
            if off_map.any():
                skipped["off_map"] = int(off_map.sum())
            keep = np.flatnonzero(~np.isnan(flat.depth) & ~off_map)
            kept.append((work, keep, first + flat.frame[keep]))
        first = own.stop
    if kept:
        _project(osm_map, camera, mount, kept, cfg, rot_f, pos_f, up_f, level_f, sig_pos_f,
                 sig_yaw_f, t_f)
    return works


def _project(osm_map: OsmMap, camera: CameraModel, mount: Rigid,
             kept: Sequence[tuple[_Work, npt.NDArray[np.int64], npt.NDArray[np.int64]]],
             cfg: GroundingConfig, rot_f: FloatArray, pos_f: FloatArray, up_f: FloatArray,
             level_f: FloatArray, sig_pos_f: FloatArray, sig_yaw_f: FloatArray,
             t_f: FloatArray) -> None:
    """Project the ``kept`` detections (per work: its rows with a depth on the map and
    their frames in the ``*_f`` arrays) of windows with one camera, and hand each work
    its rows of the result."""
    fi = np.concatenate([frame for _, _, frame in kept])
    bbox = np.concatenate([work.flat.bbox[keep] for work, keep, _ in kept])
    pixels = np.concatenate([work.flat.point[keep] for work, keep, _ in kept])
    depth = np.concatenate([work.flat.depth[keep] for work, keep, _ in kept])
    # NaN where the depth model applies: those rows come out as with no sigmas given
    depth_sigma = np.concatenate([work.flat.depth_sigma[keep] for work, keep, _ in kept])
    source: Literal["stereo", "given"] = (
        "stereo" if camera.stereo_baseline_m is not None else "given")
    labels = [work.flat.label[i] for work, keep, _ in kept for i in keep]
    # Extreme but finite inputs (a baseline of 1e-300 m) overflow here to infinities;
    # _check_projected names the detection.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        try:
            proj = project_pixels(osm_map.frame, camera, mount, rot_f, pos_f[fi], pixels,
                                  depth, depth_source=source,
                                  sigma_pos_m=sig_pos_f[fi], sigma_yaw_rad=sig_yaw_f[fi],
                                  sigma_disp_px=cfg.sigma_disp_px, sigma_px=cfg.sigma_px,
                                  sigma_depth_m=(depth_sigma if np.isfinite(depth_sigma).any()
                                                 else None),
                                  rot_index=fi)
            az = bearing_interval(camera, mount, rot_f, bbox, rot_index=fi)
            # Heights above the robot's own ground level (ground_height): along the local
            # vertical, from the body height below the pose. A pose error moves point and
            # ground together.
            up = up_f[fi]
            ground = pos_f[fi] - cfg.body_height_m * up
            cam_up = np.einsum("ij,ij->i", proj.camera_enu - ground, up)
            heights = np.column_stack([np.einsum("ij,ij->i", proj.point_enu - ground, up), cam_up])
            is_bldg = np.array([lab == "building" for lab in labels], dtype=bool)
            if cfg.association.facade_foot and is_bldg.any():
                heights[is_bldg, 0] = foot_heights(camera, mount.rotation, level_f[fi[is_bldg]],
                                                   bbox[is_bldg], depth[is_bldg],
                                                   cam_up[is_bldg])
        except InvalidInput as exc:
            if exc.field == "pixels":
                for work, keep, _ in kept:
                    named = _distorted_pixel(work.window, work.flat, keep, camera)
                    if named is not None:
                        raise named from exc
            raise
    start = 0
    for work, keep, _ in kept:
        own = slice(start, start + len(keep))
        start = own.stop
        point, cov, cam = proj.point_enu[own], proj.cov_enu[own], proj.camera_enu[own]
        _check_projected(work.flat, keep, point, cov, cam)
        work.keep, work.labels = keep, labels[own]
        work.tracks = [work.flat.track[i] for i in keep]
        work.t_obs, work.point, work.cov = t_f[fi[own]], point.copy(), cov.copy()
        work.cam, work.az, work.heights = cam.copy(), az[own].copy(), heights[own].copy()


def _associate_all(osm_map: OsmMap, works: Sequence[_Work], cfg: GroundingConfig) -> None:
    """The building, path and own-path association of ``works``, one update per kind."""
    for kind in ("building", "path"):
        parts = []
        for work in works:
            rows = np.array([i for i, lab in enumerate(work.labels) if lab == kind], np.int64)
            if len(rows):
                parts.append((work, rows))
        if parts:
            _associate(osm_map, kind, parts, cfg,
                       kind == "path" or cfg.association.facade_foot)
    on_map = [(w, w.on_map_f) for w in works if w.on_map_f.any()]  # off it: nothing to match
    if cfg.association.own_path and on_map:
        # The robot changes ways as it moves: each window grounds the way under it
        # from that window's poses alone (60 poses at 20 Hz are plenty).
        robot_key = f"path:{ROBOT_PATH_TRACK}"
        prior = TrackBelief.new(cfg.association)
        # Pose covariance; the floor keeps it positive definite for a perfect fix.
        covs = [(np.maximum(w.sig_pos_f[m], 0.05) ** 2)[:, None, None] * np.eye(2)[None]
                for w, m in on_map]
        beliefs = own_path_updates(osm_map, [prior] * len(on_map),
                                  [w.t_f[m] for w, m in on_map],
                                  [w.pos_f[m, :2] for w, m in on_map], cfg.association, covs)
        for (work, _), belief in zip(on_map, beliefs, strict=True):
            work.beliefs[robot_key] = belief
            work.touched[robot_key] = "path"


def _finish(osm_map: OsmMap, work: _Work, cfg: GroundingConfig,
            ) -> tuple[WindowResult, RecordingState]:
    """Persons, counts and facts of one associated window, and its new state."""
    state, flat, persons, touched = work.state, work.flat, work.persons, work.touched
    gallery = state.gallery
    seen_at: dict[str, FloatArray] = {}
    # smoothed window speeds (km/h, sigma); None: the track is no one object's
    speeds: dict[str, tuple[float, float] | None] = {}
    if len(work.labels):
        labels, tracks = work.labels, work.tracks
        person_rows = [i for i, lab in enumerate(labels) if lab == "person"]
        if person_rows:
            gallery, names = _pseudonyms(state, [tracks[i] for i in person_rows],
                                         [flat.embedding[i] for i in work.keep[person_rows]],
                                         work.t_obs[person_rows], cfg)
            pseudonyms = dict(zip([f"person:{tracks[i]}" for i in person_rows], names,
                                  strict=True))
            update_persons(person_rows, tracks, work.t_obs, work.point, work.cov, persons,
                     pseudonyms, cfg, touched, work.skipped, speeds)
        seen_at = _mean_points(labels, tracks, work.point[:, :2])
    # The gallery numbers the persons; a recording without one has seen none yet.
    n_persons = state.n_persons if gallery is None else gallery.next_index - 1
    for name in touched:
        if name.startswith("person:"):
            if persons[name].frame_origin is None:  # a track this window made
                persons[name] = replace(persons[name], frame_origin=osm_map.frame.origin)
            seen_at[name] = persons[name].state.x[[0, 2]].copy()  # [e, ve, n, vn]
    rot_end = work.rot_f[-1]
    yaw_end = float(np.arctan2(rot_end[1, 0], rot_end[0, 0]))
    relative = {name: distance_bearing(point, work.pos_f[-1, :2], yaw_end)
                for name, point in seen_at.items()}
    counted = [i for i, lab in enumerate(flat.label) if lab not in ("building", "path")]
    counts = count_tracks([flat.label[i] for i in counted], [flat.track[i] for i in counted],
                          valid_labels=LABELS).as_dict() if counted else {}
    facts = facts_for(osm_map, touched, work.beliefs, persons, relative, speeds,
                      cfg.name_languages)
    t_last = work.window.frames[-1].t_s
    if state.t_last_s is not None:
        t_last = max(t_last, state.t_last_s)  # within the slack of check_clock
    new_state = replace(state, beliefs=work.beliefs, persons=persons, n_persons=n_persons,
                        gallery=gallery, windows_applied=state.windows_applied + 1,
                        t_last_s=t_last)
    return WindowResult(work.window.window_id, facts, counts, work.skipped), new_state


def foot_heights(camera: CameraModel, body_from_camera_rot: FloatArray,
                 world_from_body_rot: FloatArray, bbox: FloatArray, depth_m: FloatArray,
                 camera_height_m: FloatArray) -> FloatArray:
    """Height (m) above the ground of each box's bottom-centre pixel at its depth.

    A building's box ends at the facade's foot: the pixel ``((x0 + x1) / 2, y1)``
    at optical z ``depth_m`` is the point ``z (x, y, 1)`` in the camera frame
    (``x, y``: undistorted normalized coordinates), whose height is the camera's
    plus the ENU up component of that vector (``facade_foot``).

    Args:
        camera: the camera model.
        body_from_camera_rot: (3, 3) rotation of the camera mount.
        world_from_body_rot: (N, 3, 3) rotations from body to the local ENU axes
            (the pose's attitude: up is the local vertical).
        bbox: (N, 4) boxes, pixels.
        depth_m: (N,) optical z (m).
        camera_height_m: (N,) the camera's height above the ground (m).
    """
    xy = camera.undistort(np.column_stack([(bbox[:, 0] + bbox[:, 2]) / 2, bbox[:, 3]]))
    up = (world_from_body_rot @ body_from_camera_rot)[:, 2, :]  # ENU up of the optical axes
    out: FloatArray = camera_height_m + depth_m * (up[:, 0] * xy[:, 0] + up[:, 1] * xy[:, 1]
                                                   + up[:, 2])
    return out


def _wire_index(flat: _Flat, row: int) -> tuple[int, int]:
    """``(frame, detection)`` indices in the window of flattened detection ``row``."""
    f = int(flat.frame[row])
    return f, int(np.sum(flat.frame[:row] == f))


def _check_boxes(flat: _Flat, camera: CameraModel) -> None:
    try:
        check_bboxes(flat.bbox, camera)
    except InvalidInput as exc:
        # Name the wire field of the first box that lies outside the image.
        inside = ((flat.bbox[:, 2] > 0) & (flat.bbox[:, 0] < camera.width_px)
                  & (flat.bbox[:, 3] > 0) & (flat.bbox[:, 1] < camera.height_px))
        f, j = _wire_index(flat, int(np.flatnonzero(~inside)[0]) if (~inside).any() else 0)
        raise InvalidInput(f"frames[{f}].detections[{j}].bbox_xyxy_px", exc.reason) from exc


def _check_projected(flat: _Flat, keep: npt.NDArray[np.int64], point: FloatArray,
                     cov: FloatArray, cam: FloatArray) -> None:
    """Every kept detection projected to a finite point, camera and a ground covariance
    the association can use (symmetric positive definite), else an error naming the
    first detection that did not.

    Extreme but finite inputs (a focal length or baseline of 1e-9, a box edge at
    1e300 px) project to infinities or to a covariance that rounding left singular;
    the association would refuse them naming an array of no request.

    Raises:
        InvalidInput: at ``frames[i].detections[j]``.
    """
    c = cov[:, :2, :2]
    bad = ~(np.isfinite(point).all(axis=1) & np.isfinite(cam).all(axis=1)
            & np.isfinite(c).all(axis=(1, 2))) | not_spd(c)
    if bad.any():
        f, j = _wire_index(flat, int(keep[int(np.flatnonzero(bad)[0])]))
        raise InvalidInput(f"frames[{f}].detections[{j}]",
                           "projects to no finite ground position with a usable uncertainty "
                           "(check camera: fx_px, fy_px, cx_px, cy_px, stereo_baseline_m, "
                           "body_from_camera; and the detection's bbox_xyxy_px, depth_m)")


def _distorted_pixel(window: Window, flat: _Flat, keep: npt.NDArray[np.int64],
                     camera: CameraModel) -> InvalidInput | None:
    """The first kept detection with a pixel that ``camera.distortion`` cannot invert,
    named by its wire field; None when every pixel the projection reads inverts.

    The pixels read are the detection's point (``point_px``, else its box centre),
    its box's left and right edges at mid-height (bearing) and its bottom centre
    (a facade's foot).
    """
    bbox = flat.bbox[keep]
    mid_y = (bbox[:, 1] + bbox[:, 3]) / 2
    read = np.stack([flat.point[keep], np.column_stack([bbox[:, 0], mid_y]),
                     np.column_stack([bbox[:, 2], mid_y]),
                     np.column_stack([(bbox[:, 0] + bbox[:, 2]) / 2, bbox[:, 3]])])  # (4, N, 2)
    bad = ~camera.invertible(read.reshape(-1, 2)).reshape(4, -1)
    failing = np.flatnonzero(bad.any(axis=0))
    if not len(failing):
        return None
    r = int(failing[0])
    f, j = _wire_index(flat, int(keep[r]))
    which = int(np.flatnonzero(bad[:, r])[0])
    given = window.frames[f].detections[j].point_px is not None
    field = "point_px" if which == 0 and given else "bbox_xyxy_px"
    x, y = read[which, r]
    return InvalidInput(f"frames[{f}].detections[{j}].{field}",
                        f"pixel ({x:.1f}, {y:.1f}) lies outside the region where "
                        "camera.distortion can be inverted (check the coefficients)")


def _associate(osm_map: OsmMap, kind: Literal["building", "path"],
               parts: Sequence[tuple[_Work, npt.NDArray[np.int64]]], cfg: GroundingConfig,
               with_heights: bool) -> None:
    """Update the ``kind`` tracks of each work's ``rows`` (its detections of that kind),
    all works in one association update; ``with_heights``: pass the point and camera
    heights above the local ground (``ground_height``, ``facade_foot``)."""
    names_of, index, offset = [], [], 0
    pairs = []
    for work, rows in parts:
        names = [f"{kind}:{work.tracks[i]}" for i in rows]
        unique, track_index = np.unique(names, return_inverse=True)
        local = track_index.astype(np.int64).reshape(-1)
        if (cfg.association.exclusive_masks and len(unique) > 1
                and (kind == "path" or cfg.association.exclude_buildings)):
            # Observations at one instant are one frame's masks.
            covisible = covisible_pairs(local, work.t_obs[rows])
            if covisible is None:  # thousands of one-box tracks: left out, counted
                work.skipped[f"{kind}_tracks_without_exclusion"] = len(unique)
            else:
                pairs.append(covisible + offset)
        names_of.append(unique)
        index.append(local + offset)
        offset += len(unique)

    def cat(field: str, col: int | None = None) -> FloatArray:
        arrays = [getattr(w, field)[rows] for w, rows in parts]
        out = np.concatenate(arrays)
        return out if col is None else out[:, col]

    point, cov, cam = cat("point"), cat("cov"), cat("cam")
    heights = cat("heights") if with_heights else None
    obs = Observations.build(np.concatenate(index), cat("t_obs"), point[:, :2],
                             cov[:, :2, :2], cam[:, :2], cat("az", 0), cat("az", 1),
                             None if heights is None else heights[:, 0],
                             None if heights is None else heights[:, 1],
                             height_is_foot=kind == "building")
    fresh = TrackBelief.new(cfg.association)  # immutable: one for every new track
    prior = [w.beliefs.get(str(u), fresh)
             for (w, _), unique in zip(parts, names_of, strict=True) for u in unique]
    posterior = associate(osm_map, kind, prior, obs, cfg.association)
    a = cfg.association
    if pairs and (kind == "path" or a.exclude_buildings):
        posterior = exclude(posterior, np.concatenate(pairs), a.mask_split_prob)
    start = 0
    for (work, _), unique in zip(parts, names_of, strict=True):
        for name, belief in zip(unique, posterior[start:start + len(unique)], strict=True):
            work.beliefs[str(name)] = belief
            work.touched[str(name)] = kind
        start += len(unique)


def _pseudonyms(state: RecordingState, tracks: Sequence[str],
                embeddings: Sequence[list[float] | None], t_s: FloatArray,
                cfg: GroundingConfig) -> tuple[Gallery, list[str]]:
    """Pseudonyms of a window's person observations from the recording's gallery.

    Every observation is folded in, in time order, so an identity is busy for
    as long as its track is seen and a second, simultaneous track cannot take
    it over. A recording stored before the gallery existed continues its
    numbering from ``n_persons``. The gallery keeps the identities seen within
    ``reid_memory_s`` (:meth:`Gallery.retire`); a track of an older one keeps the
    pseudonym of its person record.
    """
    gallery = state.gallery or Gallery(next_index=state.n_persons + 1)
    horizon = float(np.min(t_s)) - cfg.reid_memory_s
    # Identities unseen for reid_memory_s are matched no more; without an embedding
    # they are dropped, so that the gallery (read and written with every window that
    # has persons) does not grow with the recording's length.
    gallery = gallery.forget(horizon).retire(horizon)
    rows = [(f"person:{track}", emb, float(t))
            for track, emb, t in zip(tracks, embeddings, t_s.tolist(), strict=True)]
    for name in dict.fromkeys(row[0] for row in rows):
        known = state.persons.get(name)
        if name not in gallery.tracks and known is not None and known.pseudonym:
            # a retired person's track back after reid_memory_s: the same pseudonym
            gallery = gallery.restore(name, known.pseudonym, known.state.t_s)
    names, gallery = assign_many(gallery, rows, cfg.reid)
    return gallery, names


def _mean_points(labels: Sequence[str], tracks: Sequence[str],
                 points: FloatArray) -> dict[str, FloatArray]:
    """Mean ENU (east, north) of each building and path track's points in the window."""
    rows: dict[str, list[int]] = {}
    for i, (label, track) in enumerate(zip(labels, tracks, strict=True)):
        if label in ("building", "path"):
            rows.setdefault(f"{label}:{track}", []).append(i)
    return {name: points[idx].mean(axis=0) for name, idx in rows.items()}


__all__ = [
    "EVIDENCE_TOP",
    "GALLERY",
    "ROBOT_PATH_TRACK",
    "STATEFUL",
    "TRACKER_PREFIX",
    "TRACK_PREFIX",
    "GroundingConfig",
    "RecordingState",
    "WindowResult",
    "facts_for",
    "finalize",
    "foot_heights",
    "ground_window",
    "ground_windows",
    "touched_tracks",
    "track_window",
    "tracker_tracks",
    "untracked_labels",
]
