"""A robot's clock may count from boot or Unix time: the grounding is the same; a
window from before the last applied frame is refused.

The sample recording's times (from 0 s) are shifted to Unix time (1.766e9 s, where
a float64 resolves 2.4e-7 s) and both are grounded from scratch. Differences are
what a float's rounding of the shifted times allows, nothing more: the same OSM
matches with the same beliefs, speeds to 1e-4 km/h. (A shift by a fraction of
``association_stride_s`` moves the clock's cells over the frames and so changes
which frame each cell keeps: a different, equally valid subsample.)
"""

from __future__ import annotations

import pytest
from replay import replay
from window_time import later

from pgg.demo import SAMPLE
from pgg.errors import InvalidInput
from pgg.grounding import window as win
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.schemas import Fact, Window
from pgg.sim import read_recording

UNIX_S = 1_766_000_000.0  # 2025-12-17


def _facts(windows: list[Window]) -> tuple[list[dict[tuple[str, str], Fact]], list[Fact]]:
    cfg = win.GroundingConfig()
    state, results = replay(windows, cfg)
    out = [{(f.kind, f.track_id): f for f in result.facts} for result in results]
    return out, win.finalize(state, cfg)


# whole multiples of the strides (0.1 s, 0.25 s), whose cells are of the clock itself
@pytest.mark.parametrize("dt", [UNIX_S, 3 * 86_400.0])
def test_the_clock_origin_does_not_change_the_grounding(dt: float) -> None:
    windows = read_recording(SAMPLE).windows[:24]
    assert windows[0].t_start_s < 10.0  # the sample counts from its start
    base, base_final = _facts(windows)
    moved, moved_final = _facts([later(w, dt) for w in windows])
    n_path = 0
    for a, b in zip(base, moved, strict=True):
        assert a.keys() == b.keys()
        for key, fa in a.items():
            fb = b[key]
            assert fb.osm_id == fa.osm_id, key
            if fa.probability is not None:
                assert fb.probability == pytest.approx(fa.probability, abs=1e-6), key
                n_path += key[0] == "path"
            if fa.speed_kmh is not None:
                assert fb.speed_kmh == pytest.approx(fa.speed_kmh, abs=1e-4), key
    assert n_path > 50
    speeds = {f.track_id: f.speed_kmh for f in base_final}
    assert speeds and speeds == pytest.approx({f.track_id: f.speed_kmh for f in moved_final},
                                              abs=0.02)


def test_a_window_before_the_last_applied_frame_is_refused() -> None:
    osm_map = load_map(BUNDLED_MAP)
    windows = read_recording(SAMPLE).windows[:3]
    state = win.RecordingState()
    for w in windows[:2]:
        _, state = win.ground_window(osm_map, w, state)
    assert state.t_last_s == windows[1].frames[-1].t_s
    back = later(windows[2], windows[0].t_start_s - windows[2].t_start_s)
    with pytest.raises(InvalidInput) as info:
        win.ground_window(osm_map, back, state)
    assert info.value.field == "frames[0].t_s"
    assert f"last applied frame at {state.t_last_s} s (after 2 windows)" in info.value.reason
    # grounded together with another recording's window, it fails alone
    out = win.ground_windows(osm_map, [(back, state), (windows[0], win.RecordingState())])
    assert isinstance(out[0], InvalidInput)
    assert not isinstance(out[1], Exception) and out[1][1].t_last_s == windows[0].frames[-1].t_s
    # within FRAME_TIME_SLACK_S of the last frame (a shared boundary frame) is applied
    edge = later(windows[2], state.t_last_s - 0.5e-3 - windows[2].frames[0].t_s)
    _, after = win.ground_window(osm_map, edge, state)
    assert after.windows_applied == 3 and after.t_last_s == edge.frames[-1].t_s
