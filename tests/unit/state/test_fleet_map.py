"""The fleet's map: a map replaced at one gateway reaches every grounding stage.

Two pipelines share a state store and a map registry, as two gateways (or two
grounding replicas) of one deployment do; each starts on map A. A replacement
through one must be what the other grounds on, maps only move forward, and the
failures are loud.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from fleet_map_data import building_window, write_maps

import pgg.stages as stages
from pgg.errors import PggError, UpstreamUnavailable
from pgg.osm.load import load_map
from pgg.pipeline import LocalGrounding, Pipeline, recording_key
from pgg.state import MemoryStore
from pgg.state.maps import MemoryMapRegistry, map_sha256


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    return write_maps(tmp_path)


def _stage(path: Path, maps: MemoryMapRegistry | None) -> LocalGrounding:
    return LocalGrounding(load_map(path), map_sha256=map_sha256(path.read_bytes()), maps=maps)


def _fleet(files: dict[str, Path], **kw: Any) -> tuple[Pipeline, Pipeline, MemoryMapRegistry]:
    store, maps = MemoryStore(), MemoryMapRegistry()
    first = Pipeline(store, _stage(files["a"], maps), maps=maps, **kw)
    second = Pipeline(store, _stage(files["a"], maps), maps=maps, **kw)
    return first, second, maps


def _building(pipe: Pipeline, seq: int) -> str | None:
    result = asyncio.run(pipe.process(building_window(seq)))
    (fact,) = [f for f in result.facts if f.kind == "building"]
    return fact.name


def test_a_map_replaced_at_one_gateway_is_what_the_other_grounds_on(
        files: dict[str, Path]) -> None:
    first, second, maps = _fleet(files, map_check_s=0.0)
    assert _building(second, 0) == "Alpha"
    info = asyncio.run(first.replace_map(files["b"].read_bytes(), "osm"))
    assert info.sha256 == map_sha256(files["b"].read_bytes())  # hashlib of the file
    assert asyncio.run(maps.current()) == info.sha256
    assert _building(second, 1) == "Beta"
    assert asyncio.run(second.map_info()).sha256 == info.sha256
    # the recording's tracks, seen on either map, are reported on the fleet's map
    tracks = asyncio.run(first.tracks(recording_key("r", "rec"))).tracks
    assert {(f.track_id, f.name) for f in tracks if f.kind == "building"} >= {("b1", "Beta")}


def test_a_stale_name_never_swaps_a_stage_back(files: dict[str, Path]) -> None:
    maps = MemoryMapRegistry()
    stage = _stage(files["a"], maps)
    b = files["b"].read_bytes()
    asyncio.run(maps.publish(b, "osm"))
    asyncio.run(stage.use_map(map_sha256(b)))
    assert asyncio.run(stage.map_info()).sha256 == map_sha256(b)
    # a gateway that still names map A (its cache is a second old): B stays
    asyncio.run(stage.use_map(map_sha256(files["a"].read_bytes())))
    assert asyncio.run(stage.map_info()).sha256 == map_sha256(b)


def test_the_cached_name_is_read_again_after_map_check_s(files: dict[str, Path]) -> None:
    first, second, _ = _fleet(files, map_check_s=3600.0)
    assert _building(second, 0) == "Alpha"  # reads (and caches) "nothing published"
    asyncio.run(first.replace_map(files["b"].read_bytes(), "osm"))
    assert _building(second, 1) == "Alpha"  # within map_check_s: its own map
    second.map_check_s = 0.0
    assert _building(second, 2) == "Beta"
    assert _building(first, 3) == "Beta"  # the replacing gateway knew at once


def test_a_stage_without_a_registry_says_what_to_set(files: dict[str, Path]) -> None:
    stage = _stage(files["a"], None)
    with pytest.raises(UpstreamUnavailable, match="set PGG_REDIS_URL on every grounding"):
        asyncio.run(stage.use_map("f" * 64))
    asyncio.run(stage.use_map(None))  # no fleet map named: its own
    asyncio.run(stage.use_map(map_sha256(files["a"].read_bytes())))


def test_a_missing_or_broken_registry_file_is_loud_and_keeps_the_map(
        files: dict[str, Path]) -> None:
    maps = MemoryMapRegistry()
    stage = _stage(files["a"], maps)
    a_sha = map_sha256(files["a"].read_bytes())
    broken = asyncio.run(maps.publish(b"<osm><broken", "osm"))
    with pytest.raises(PggError, match=f"fleet's map {broken[:12]} does not load") as info:
        asyncio.run(stage.use_map(broken))
    assert not isinstance(info.value, UpstreamUnavailable)
    assert asyncio.run(stage.map_info()).sha256 == a_sha
    maps._files.clear()  # expired
    with pytest.raises(UpstreamUnavailable, match="not in the map registry"):
        asyncio.run(stage.use_map(broken))
    assert asyncio.run(stage.map_info()).sha256 == a_sha


def test_a_bad_upload_is_not_published(files: dict[str, Path]) -> None:
    first, second, maps = _fleet(files, map_check_s=0.0)
    with pytest.raises(PggError):
        asyncio.run(first.replace_map(b"<osm><broken", "osm"))
    assert asyncio.run(maps.current()) is None
    assert _building(second, 0) == "Alpha"


def test_a_fleet_map_that_does_not_load_here_is_not_loaded_for_every_window(
        files: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    """Each window names the fleet's map: without a memory of the failure each would
    start a loader child of its own (for up to PGG_MAP_LOAD_TIMEOUT_S)."""
    loads: list[int] = []
    real = stages._load_bytes

    def counted(*args: Any) -> Any:
        loads.append(1)
        return real(*args)

    monkeypatch.setattr(stages, "_load_bytes", counted)
    maps = MemoryMapRegistry()
    stage = _stage(files["a"], maps)
    broken = asyncio.run(maps.publish(b"<osm><broken", "osm"))
    for _ in range(3):
        with pytest.raises(PggError, match=f"fleet's map {broken[:12]} does not load here"):
            asyncio.run(stage.use_map(broken))
    assert len(loads) == 1
    monkeypatch.setattr(stages, "MAP_RETRY_S", 0.0)
    stage._failed_map = None  # the retry time has passed
    with pytest.raises(PggError):
        asyncio.run(stage.use_map(broken))
    assert len(loads) == 2
    # a good map published later loads at once
    good = asyncio.run(maps.publish(files["b"].read_bytes(), "osm"))
    asyncio.run(stage.use_map(good))
    assert asyncio.run(stage.map_info()).sha256 == good
