"""ground_windows: several windows grounded in one association update, each exactly as alone."""

from __future__ import annotations

from typing import Any

import pytest

from pgg.errors import InvalidInput
from pgg.grounding.config import AssociationConfig
from pgg.grounding.window import (
    GroundingConfig,
    RecordingState,
    WindowResult,
    ground_window,
    ground_windows,
)
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import Window
from pgg.sim import ScenarioConfig, simulate
from pgg.state.records import encode_state


@pytest.fixture(scope="module")
def vaduz() -> OsmMap:
    return load_map(BUNDLED_MAP)


@pytest.fixture(scope="module")
def recordings(vaduz: OsmMap) -> list[list[Window]]:
    # four robots on different routes (one with its own track ids dropped, so
    # pgg's tracker runs), the same clock
    recs = [simulate(vaduz, ScenarioConfig(robot_id=f"r{i}"), seed=40 + i, minutes=0.3,
                     recording_id=f"rec{i}").windows for i in range(4)]
    recs[3] = [w.model_copy(update={"frames": [
        f.model_copy(update={"detections": [d.model_copy(update={"track_id": None})
                                            for d in f.detections]})
        for f in w.frames]}) for w in recs[3]]
    return recs


def _same(a: tuple[WindowResult, RecordingState], b: tuple[WindowResult, RecordingState],
          ) -> None:
    assert [f.model_dump_json() for f in a[0].facts] == [f.model_dump_json() for f in b[0].facts]
    assert (a[0].window_id, a[0].counts, a[0].skipped) == (b[0].window_id, b[0].counts,
                                                           b[0].skipped)
    assert encode_state(a[1]) == encode_state(b[1])  # every belief and filter, bit for bit


@pytest.mark.parametrize("model", ["default", "paper"])
def test_batched_equals_each_window_alone(vaduz: OsmMap, recordings: list[list[Window]],
                                          model: str) -> None:
    cfg = GroundingConfig(association=getattr(AssociationConfig, model)())
    alone = [RecordingState() for _ in recordings]
    batched = [RecordingState() for _ in recordings]
    n = min(len(r) for r in recordings)
    assert n >= 5
    for k in range(n):
        outs = ground_windows(vaduz, [(r[k], batched[i]) for i, r in enumerate(recordings)],
                              cfg)
        assert len(outs) == len(recordings)
        for i, r in enumerate(recordings):
            one = ground_window(vaduz, r[k], alone[i], cfg)
            out = outs[i]
            assert not isinstance(out, Exception)
            _same(out, one)
            alone[i], batched[i] = one[1], out[1]
    assert any(s.beliefs for s in alone) and any(s.persons for s in alone)


def test_two_windows_of_one_recording_are_independent(vaduz: OsmMap,
                                                      recordings: list[list[Window]]) -> None:
    # the same window twice from the same state: each result is the lone one, and the
    # state they came from is left as it was (person histories are copied, not grown)
    state = RecordingState()
    for w in recordings[0][:2]:
        state = ground_window(vaduz, w, state)[1]
    assert state.persons
    before = encode_state(state)
    w = recordings[0][2]
    outs = ground_windows(vaduz, [(w, state), (w, state)])
    assert encode_state(state) == before
    one = ground_window(vaduz, w, state)
    assert encode_state(state) == before
    for out in outs:
        assert not isinstance(out, Exception)
        _same(out, one)
        assert any(p.n_observations > state.persons[n].n_observations
                   for n, p in out[1].persons.items() if n in state.persons)


def test_a_bad_window_gets_its_own_error_and_costs_the_others_nothing(
        vaduz: OsmMap, recordings: list[list[Window]]) -> None:
    good = [recordings[0][0], recordings[1][0]]
    frames = list(recordings[2][0].frames)
    det = frames[1].detections[0].model_copy(update={"bbox_xyxy_px": [5000.0, 5000.0,
                                                                      5100.0, 5100.0]})
    frames[1] = frames[1].model_copy(update={"detections": [det, *frames[1].detections[1:]]})
    bad = recordings[2][0].model_copy(update={"frames": frames})
    with pytest.raises(InvalidInput) as lone:
        ground_window(vaduz, bad, RecordingState())
    outs = ground_windows(vaduz, [(good[0], RecordingState()), (bad, RecordingState()),
                                  (good[1], RecordingState())])
    assert isinstance(outs[1], InvalidInput)
    assert outs[1].field == lone.value.field == "frames[1].detections[0].bbox_xyxy_px"
    for out, w in ((outs[0], good[0]), (outs[2], good[1])):
        assert not isinstance(out, Exception)
        _same(out, ground_window(vaduz, w, RecordingState()))


def test_no_windows(vaduz: OsmMap) -> None:
    assert ground_windows(vaduz, []) == []


def test_an_unexpected_error_fails_its_own_window_only(
        vaduz: OsmMap, recordings: list[list[Window]], monkeypatch: pytest.MonkeyPatch) -> None:
    """A bug (not a PggError) in one window's preparation or finish comes back as that
    window's result; a failing joint association falls back to each window alone."""
    from pgg.grounding import window as win

    items = [(r[0], RecordingState()) for r in recordings]
    alone = [ground_window(vaduz, w, s) for w, s in items]
    doomed = items[1][0].window_id
    real_prepare, real_finish = win._prepare_group, win._finish

    def prepare(osm_map: OsmMap, group: list[tuple[Window, RecordingState]],
                *args: object) -> object:
        # the windows of one camera are prepared together, then, should that fail,
        # each alone: the bug fails the group and then the doomed window only
        if any(window.window_id == doomed for window, _ in group):
            raise RuntimeError("bug in prepare")
        return real_prepare(osm_map, group, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(win, "_prepare_group", prepare)
    outs = ground_windows(vaduz, items)
    assert isinstance(outs[1], RuntimeError) and str(outs[1]) == "bug in prepare"
    for i in (0, 2):
        out = outs[i]
        assert not isinstance(out, Exception)
        _same(out, alone[i])
    monkeypatch.setattr(win, "_prepare_group", real_prepare)

    def finish(osm_map: OsmMap, work: Any, cfg: GroundingConfig) -> object:
        if work.window.window_id == doomed:
            raise KeyError("bug in finish")
        return real_finish(osm_map, work, cfg)

    monkeypatch.setattr(win, "_finish", finish)
    outs = ground_windows(vaduz, items)
    assert isinstance(outs[1], KeyError)
    assert all(not isinstance(outs[i], Exception) for i in (0, 2))
    monkeypatch.setattr(win, "_finish", real_finish)

    calls = []

    def associate_all(*args: object) -> None:
        calls.append(len(args[1]))  # type: ignore[arg-type]
        if len(args[1]) > 1:  # type: ignore[arg-type]
            raise ValueError("bug in the joint association")
        return real_associate(*args)  # type: ignore[arg-type]

    real_associate = win._associate_all
    monkeypatch.setattr(win, "_associate_all", associate_all)
    outs = ground_windows(vaduz, items)
    assert calls == [len(items)] + [1] * len(items)  # the batch, then each alone
    for out, one in zip(outs, alone, strict=True):
        assert not isinstance(out, Exception)
        _same(out, one)


def test_windows_of_several_cameras_in_one_batch_are_each_as_alone(
        vaduz: OsmMap, recordings: list[list[Window]]) -> None:
    # The windows of one camera are projected together; a robot with another lens
    # (focal length, distortion) or mounting in the same batch is projected apart.
    def with_camera(window: Window, **update: Any) -> Window:
        return window.model_copy(update={"camera": window.camera.model_copy(update=update),
                                          "window_id": f"{window.window_id}-{len(update)}"})

    base = recordings[0][1].camera
    tilted = base.body_from_camera.model_copy(update={"translation_m": (0.3, 0.1, 1.1)})
    windows = [recordings[0][1], with_camera(recordings[1][1], fx_px=base.fx_px * 1.05),
               recordings[2][1], with_camera(recordings[3][1], body_from_camera=tilted,
                                             distortion=(-0.05, 0.01, 0.0, 0.0, 0.0)),
               with_camera(recordings[0][2], fx_px=base.fx_px * 1.05)]
    assert len({w.camera for w in windows}) == 3
    outs = ground_windows(vaduz, [(w, RecordingState()) for w in windows])
    for out, w in zip(outs, windows, strict=True):
        assert not isinstance(out, Exception)
        _same(out, ground_window(vaduz, w, RecordingState()))
