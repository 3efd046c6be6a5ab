"""Frames at a time already seen: a window cut at a shared frame, two frames at one time.

A robot that cuts its windows at a shared frame sends that frame twice, as the last
of one window and the first of the next (README, API: allowed within 1 ms). For a
person the resent frame is no new sighting: its online state and kept history are
exactly those of the recording without the resent frames, and so are its speeds.
Before, a person whose sighting in that frame the gate had rejected (the rejection
keeps it in the history without moving the filter's time) got that time twice in its
history, and the smoother refused the window: 422 at an internal ``t_s[i]``.
"""

from __future__ import annotations

import itertools

import numpy as np
from replay import replay

from pgg.demo import SAMPLE
from pgg.grounding import window as win
from pgg.schemas import Window
from pgg.sim import read_recording

N_WINDOWS = 24


def _shared(windows: list[Window]) -> list[Window]:
    """Every window after the first starting with its predecessor's last frame."""
    out = [windows[0]]
    for prev, w in itertools.pairwise(windows):
        first = prev.frames[-1]
        out.append(w.model_copy(update={"t_start_s": first.t_s,
                                        "frames": [first, *w.frames]}))
    return out


def _increasing(state: win.RecordingState) -> None:
    for name, track in state.persons.items():
        assert np.all(np.diff(track.t_s) > 0.0), name


def test_a_resent_boundary_frame_is_no_new_person_sighting() -> None:
    windows = read_recording(SAMPLE).windows[:N_WINDOWS]
    base, base_results = replay(windows)
    shared, shared_results = replay(_shared(windows))
    _increasing(shared)
    assert shared.persons.keys() == base.persons.keys() and len(base.persons) > 5
    for name, track in base.persons.items():
        other = shared.persons[name]
        assert other.t_s == track.t_s, name
        assert other.z_enu == track.z_enu, name
        np.testing.assert_array_equal(other.state.x, track.state.x)
        np.testing.assert_array_equal(other.state.P, track.state.P)
    for a, b in zip(base_results, shared_results, strict=True):
        speeds = {f.track_id: f.speed_kmh for f in a.facts if f.kind == "person"}
        assert speeds == {f.track_id: f.speed_kmh for f in b.facts if f.kind == "person"}
    cfg = win.GroundingConfig()
    assert ([(f.track_id, f.speed_kmh) for f in win.finalize(shared, cfg) if f.kind == "person"]
            == [(f.track_id, f.speed_kmh) for f in win.finalize(base, cfg)
                if f.kind == "person"])


def test_two_frames_at_one_time_are_grounded() -> None:
    windows = read_recording(SAMPLE).windows[:N_WINDOWS]
    # in every window, a frame that sees a person gets its predecessor's time
    moved = []
    for w in windows:
        frames = list(w.frames)
        for i in range(1, len(frames)):
            if any(d.label == "person" for d in frames[i].detections):
                frames[i] = frames[i].model_copy(update={"t_s": frames[i - 1].t_s})
                break
        moved.append(w.model_copy(update={"frames": frames}))
    assert moved != windows
    state, results = replay(moved)
    _increasing(state)
    assert sum(f.kind == "person" for r in results for f in r.facts) > 20
