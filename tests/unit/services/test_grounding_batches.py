"""LocalGrounding grounds concurrent calls together; each caller gets its own window's answer."""

from __future__ import annotations

import asyncio

import pytest
from window_time import later

from pgg.errors import InvalidInput
from pgg.grounding.config import AssociationConfig
from pgg.grounding.window import GroundingConfig, RecordingState, ground_window
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import Window
from pgg.sim import ScenarioConfig, simulate
from pgg.stages import LocalGrounding
from pgg.state.records import decode_state, encode_state


@pytest.fixture(scope="module")
def vaduz() -> OsmMap:
    return load_map(BUNDLED_MAP)


@pytest.fixture(scope="module")
def windows(vaduz: OsmMap) -> list[Window]:
    return [simulate(vaduz, ScenarioConfig(robot_id=f"r{i}"), seed=60 + i, minutes=0.1,
                     recording_id=f"rec{i}").windows[0] for i in range(7)]


def _bad(window: Window) -> Window:
    frames = list(window.frames)
    det = frames[0].detections[0].model_copy(update={"bbox_xyxy_px": [9000.0, 9000.0,
                                                                      9100.0, 9100.0]})
    frames[0] = frames[0].model_copy(update={"detections": [det, *frames[0].detections[1:]]})
    return window.model_copy(update={"frames": frames})


def _key(out: tuple[object, RecordingState]) -> tuple[list[str], dict[str, bytes]]:
    result, state = out
    return [f.model_dump_json() for f in result.facts], encode_state(state)  # type: ignore[attr-defined]


def test_concurrent_calls_form_one_batch_and_match_each_alone(
        vaduz: OsmMap, windows: list[Window]) -> None:
    sizes: list[int] = []
    stage = LocalGrounding(vaduz, on_batch=sizes.append)

    async def main() -> list[tuple[object, RecordingState]]:
        return list(await asyncio.gather(*(stage.ground(w, RecordingState())
                                           for w in windows)))

    outs = asyncio.run(main())
    assert sizes == [len(windows)]
    for w, out in zip(windows, outs, strict=True):
        assert _key(out) == _key(ground_window(vaduz, w, RecordingState()))


def test_max_batch_splits_and_a_lone_call_runs_alone(vaduz: OsmMap,
                                                     windows: list[Window]) -> None:
    sizes: list[int] = []
    stage = LocalGrounding(vaduz, max_batch=3, on_batch=sizes.append)

    async def main() -> None:
        await asyncio.gather(*(stage.ground(w, RecordingState()) for w in windows))
        await stage.ground(windows[0], RecordingState())

    asyncio.run(main())
    assert sizes == [3, 3, 1, 1]


def test_a_bad_window_fails_only_its_caller(vaduz: OsmMap, windows: list[Window]) -> None:
    stage = LocalGrounding(vaduz)
    items = [windows[0], _bad(windows[1]), windows[2]]

    async def main() -> list[object]:
        return list(await asyncio.gather(*(stage.ground(w, RecordingState()) for w in items),
                                         return_exceptions=True))

    outs = asyncio.run(main())
    assert isinstance(outs[1], InvalidInput)
    assert outs[1].field == "frames[0].detections[0].bbox_xyxy_px"
    for i in (0, 2):
        assert _key(outs[i]) == _key(ground_window(vaduz, items[i], RecordingState()))  # type: ignore[arg-type]


def test_configs_batch_apart(vaduz: OsmMap, windows: list[Window]) -> None:
    sizes: list[int] = []
    stage = LocalGrounding(vaduz, on_batch=sizes.append)
    paper = GroundingConfig(association=AssociationConfig.paper())
    configs = [paper if i % 2 else None for i in range(len(windows))]

    async def main() -> list[tuple[object, RecordingState]]:
        return list(await asyncio.gather(*(stage.ground(w, RecordingState(), config=c)
                                           for w, c in zip(windows, configs, strict=True))))

    outs = asyncio.run(main())
    assert sorted(sizes) == [3, 4]
    for w, c, out in zip(windows, configs, outs, strict=True):
        assert _key(out) == _key(ground_window(vaduz, w, RecordingState(), c))


def test_a_cancelled_caller_costs_the_others_nothing(vaduz: OsmMap,
                                                     windows: list[Window]) -> None:
    sizes: list[int] = []
    stage = LocalGrounding(vaduz, on_batch=sizes.append)

    async def main() -> list[tuple[object, RecordingState]]:
        tasks = [asyncio.ensure_future(stage.ground(w, RecordingState())) for w in windows[:3]]
        await asyncio.sleep(0)  # each has queued its window
        tasks[1].cancel()
        done = await asyncio.gather(tasks[0], tasks[2])
        assert tasks[1].cancelled()
        return list(done)

    outs = asyncio.run(main())
    assert sizes == [2]
    for w, out in zip((windows[0], windows[2]), outs, strict=True):
        assert _key(out) == _key(ground_window(vaduz, w, RecordingState()))


def test_records_round_trip_through_the_batch(vaduz: OsmMap, windows: list[Window]) -> None:
    stage = LocalGrounding(vaduz)
    state = ground_window(vaduz, windows[0], RecordingState())[1]
    # the same window again, 3 s later (a window may not start before the last one's end)
    next_window = later(windows[0], 3.0).model_copy(update={"window_id": "rec0/0001",
                                                             "seq": 1})

    async def main() -> tuple[object, dict[str, bytes]]:
        return await stage.ground_records(next_window, encode_state(state))

    _, records = asyncio.run(main())
    assert records == encode_state(ground_window(vaduz, next_window, decode_state(
        encode_state(state)))[1])


@pytest.mark.parametrize("bad", [0, -1, 1.5])
def test_max_batch_must_be_a_positive_int(vaduz: OsmMap, bad: object) -> None:
    with pytest.raises(InvalidInput, match="max_batch"):
        LocalGrounding(vaduz, max_batch=bad)  # type: ignore[arg-type]
