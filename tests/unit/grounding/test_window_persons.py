"""The person tracks' online updates, a track at a time, against the loop that folded
every observation in one by one (as ``update_persons`` did before ``gated_filter_run``)."""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
import pytest

from pgg.demo import SAMPLE
from pgg.errors import InvalidInput
from pgg.grounding import persons as person_module
from pgg.grounding.kalman import KalmanState, gated_predict_update, kalman_init, kalman_step
from pgg.grounding.persons import PersonTrack
from pgg.grounding.window import GroundingConfig, RecordingState, ground_window
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.sim import read_recording
from pgg.state.records import encode_person, encode_state

FloatArray = np.ndarray
Updates = Callable[..., tuple[list[str], dict[str, float]]]


def one_by_one(rows: Sequence[int], tracks: Sequence[str], t_s: FloatArray, point: FloatArray,
               cov: FloatArray, persons: dict[str, PersonTrack], pseudonyms: dict[str, str],
               cfg: GroundingConfig, touched: dict[str, str], skipped: dict[str, int],
               ) -> tuple[list[str], dict[str, float]]:
    """``person_module._person_updates`` as the observation-by-observation loop: every row
    in time order, an invalid one through ``kalman_step`` (which raises)."""
    times = t_s.tolist()
    valid = {i: bool(np.isfinite(times[i]) and np.isfinite(point[i, :2]).all()
                     and np.isfinite(cov[i, :2, :2]).all()
                     and (np.linalg.eigvalsh(0.5 * (cov[i, :2, :2] + cov[i, :2, :2].T)) > 0).all())
             for i in rows}
    rejected = 0
    own: set[str] = set()
    first_new: dict[str, float] = {}
    # per track: whether its history's last entry was folded in, and appended here
    last_in: dict[str, tuple[bool, bool]] = {}
    for i in sorted(rows, key=times.__getitem__):
        name = f"person:{tracks[i]}"
        t = times[i]
        z, r = point[i, :2], cov[i, :2, :2]
        track = persons.get(name)
        if track is not None and name not in own:
            track = replace(track, t_s=list(track.t_s), z_enu=list(track.z_enu),
                            r_enu=list(track.r_enu))
            persons[name] = track
            own.add(name)
        folded_in = True
        if track is None:
            track = PersonTrack(kalman_init(t, z, r, cfg.kalman), pseudonym=pseudonyms[name])
            own.add(name)
        elif t <= track.state.t_s:
            continue
        elif valid[i]:
            old = track.state
            gated = (old.n >= cfg.kalman.gate_after_n
                     and t - old.t_s < cfg.kalman.gate_max_gap_s)
            updated = gated_predict_update(old.x, old.P, t - old.t_s, z, r, cfg.kalman,
                                           cfg.kalman.gate_chi2 if gated else None)
            if updated is None:
                rejected += 1
                folded_in = False
            else:
                track = replace(track, state=KalmanState(*updated, t, old.n + 1))
        else:
            track = replace(track, state=kalman_step(track.state, t, z, r, cfg.kalman))
        persons[name] = track
        entry = (float(z[0]), float(z[1]))
        if track.t_s and t <= track.t_s[-1]:
            # a second observation at the history's last time: it stands in for a
            # rejected one of this window, else it is left out
            was_in, here = last_in.get(name, (True, False))
            if folded_in and not was_in and here:
                track.z_enu[-1], track.r_enu[-1] = entry, r
                track.up_m = float(point[i, 2])
                last_in[name] = (True, True)
            continue
        first_new.setdefault(name, t)
        track.t_s.append(t)
        track.z_enu.append(entry)
        track.r_enu.append(r)
        track.up_m = float(point[i, 2])
        last_in[name] = (folded_in, True)
        touched[name] = "person"
    skipped["person_outliers"] = rejected
    return sorted(own), first_new


@pytest.mark.parametrize("cfg", [GroundingConfig(),
                                 GroundingConfig(person_history_max=None,
                                                 person_window_speed="filter")])
def test_the_sample_grounds_as_one_by_one(cfg: GroundingConfig,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """Every window's facts and counts, and the state after it to the byte."""
    windows = read_recording(SAMPLE).windows
    osm_map = load_map(BUNDLED_MAP)
    results, states, state = [], [], RecordingState()
    for w in windows:
        result, state = ground_window(osm_map, w, state, cfg)
        results.append(result)
        states.append(state)
    monkeypatch.setattr(person_module, "_person_updates", one_by_one)
    state = RecordingState()
    outliers = 0
    for w, result, want in zip(windows, results, states, strict=True):
        got, state = ground_window(osm_map, w, state, cfg)
        assert got == result
        assert list(state.persons) == list(want.persons)
        assert encode_state(state) == encode_state(want)
        outliers += got.skipped.get("person_outliers", 0)
    assert outliers > 100  # the gate rejected many of the sample's depths


def _rows(rng: np.random.Generator, n: int, bad: float,
          ) -> tuple[list[str], FloatArray, FloatArray, FloatArray]:
    """Three walkers and a non-person row per frame at 20 Hz; a track now and then
    with a second box in a frame, a bled depth, or (probability ``bad``) an invalid
    row: a NaN time, position or covariance, or a covariance not positive definite."""
    tracks, t, point, cov = [], [], [], []
    for k in range(n):
        for track, v in (("a", (1.0, 0.3)), ("b", (-0.5, 1.0)), ("c", (0.2, -1.2)), ("x", None)):
            for _ in range(int(rng.choice([0, 1, 1, 1, 2]))):
                tt = 0.05 * k
                p = np.zeros(3) if v is None else np.array([*(np.array(v) * tt + 3.0),
                                                            455.0 + tt])
                p[:2] += rng.normal(0.0, 0.2, 2) + (rng.random() < 0.1) * rng.uniform(-3.0, 3.0)
                c = np.diag([0.04, 0.04, 0.1]) + 0.01 * rng.normal(size=(3, 3)) * np.eye(3)
                c[0, 1] = c[1, 0] = 0.01
                c[0, 1] += 1e-12 * (rng.random() < 0.3)  # symmetric to rounding only
                if rng.random() < bad:
                    kind = rng.integers(4)
                    if kind == 0:
                        tt = np.nan
                    elif kind == 1:
                        p[int(rng.integers(2))] = np.nan
                    elif kind == 2:
                        c[1, 1] = np.inf
                    else:
                        c[0, 1] = c[1, 0] = 1.0  # not positive definite
                tracks.append(track)
                t.append(tt)
                point.append(p)
                cov.append(c)
    return tracks, np.array(t), np.array(point), np.array(cov)


def _updates(fn: Updates, persons: dict[str, PersonTrack], args: tuple[object, ...],
             cfg: GroundingConfig) -> tuple[object, ...]:
    """What ``fn`` returns and leaves in its dicts (the tracks' records, their
    histories' times), or the error it raises."""
    persons, touched, skipped = copy.deepcopy(persons), {"building:1": "building"}, {}
    try:
        seen, first_new = fn(*args, persons, {f"person:{n}": f"Person_{n}" for n in "abc"},
                             cfg, touched, skipped)
    except InvalidInput as exc:
        return type(exc), str(exc)
    return (sorted(seen), first_new, list(touched.items()), skipped,
            [(name, encode_person(track)) for name, track in persons.items()],
            {name: track.t_s for name, track in persons.items()})


@pytest.mark.parametrize("bad", [0.0, 0.02, 0.1])
@pytest.mark.parametrize("seed", range(15))
def test_a_track_at_a_time_as_one_by_one(seed: int, bad: float) -> None:
    """Tracks new and continued (one with filter time inside the window, whose
    first boxes are left out); with invalid rows the same error, that of the
    earliest row that raised, or none where each was a second box in a frame."""
    rng = np.random.default_rng(seed)
    tracks, t, point, cov = _rows(rng, 40, bad)
    cfg = GroundingConfig()
    rows = [i for i, name in enumerate(tracks) if name != "x"]
    before = kalman_init(-0.4, [3.0, 3.0], np.eye(2) * 0.04, cfg.kalman)
    for k in range(1, 5):
        before = kalman_step(before, -0.4 + 0.1 * k, [3.0 + 0.1 * k, 3.0], np.eye(2) * 0.04,
                             cfg.kalman)
    persons = {"person:a": PersonTrack(before, [-0.4], [(3.0, 3.0)], [np.eye(2) * 0.04],
                                       "Person_a"),
               "person:b": PersonTrack(replace(before, t_s=0.5), [0.5], [(3.0, 3.0)],
                                       [np.eye(2) * 0.04], "Person_b")}
    args = (rows, tracks, t, point, cov)
    want = _updates(one_by_one, persons, args, cfg)
    assert _updates(person_module._person_updates, persons, args, cfg) == want
    if bad == 0.0:
        assert want[3]["person_outliers"] > 0  # type: ignore[index]


def test_the_earliest_failing_row_raises_and_a_second_box_is_left_out() -> None:
    """Track b's row at 0.1 s is invalid but a second box (left out); b's at 0.2 s
    fails before a's at 0.3 s (a's rows come first): b's error, then a's."""
    cfg = GroundingConfig()
    rows = list(range(8))
    tracks = ["a", "b", "b", "a", "b", "b", "a", "b"]
    t = np.array([0.0, 0.0, 0.1, 0.1, 0.1, 0.2, 0.3, 0.3])
    point = np.zeros((8, 3))
    point[:, 0] = t
    cov = np.tile(np.eye(3) * 0.04, (8, 1, 1))
    cov[4, 1, 1] = np.nan  # b's second box at 0.1 s
    point[5, 1] = np.nan  # b at 0.2 s
    cov[6, 0, 1] = cov[6, 1, 0] = 1.0  # a at 0.3 s, not positive definite
    args = (rows, tracks, t, point, cov)
    got = _updates(person_module._person_updates, {}, args, cfg)
    assert got == (InvalidInput, str(InvalidInput("z", "must be finite")))
    assert _updates(one_by_one, {}, args, cfg) == got
    point[5, 1] = 0.0
    got = _updates(person_module._person_updates, {}, args, cfg)
    assert got == (InvalidInput, str(InvalidInput("R", "must be positive definite")))
    assert _updates(one_by_one, {}, args, cfg) == got
    cov[6] = np.eye(3) * 0.04
    got = _updates(person_module._person_updates, {}, args, cfg)
    assert got[0] == ["person:a", "person:b"]
    assert [name for name, _ in got[2]] == ["building:1", "person:a", "person:b"]  # type: ignore[attr-defined]
    assert got[5] == {"person:a": [0.0, 0.1, 0.3], "person:b": [0.0, 0.1, 0.2, 0.3]}
    assert _updates(one_by_one, {}, args, cfg) == got
