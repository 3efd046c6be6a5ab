"""A grounding stage computes a map's lazy per-map values when it takes the map (start-up,
``PUT /v1/maps``), not inside the first window grounded on it."""

from __future__ import annotations

import asyncio
import gzip
from typing import Any

import pytest

from pgg.grounding import feature_geometry
from pgg.grounding.window import RecordingState
from pgg.osm import features
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.pipeline import LocalGrounding
from pgg.schemas import Window


def _forbid_lazy_work(monkeypatch: pytest.MonkeyPatch) -> None:
    def computed_in_a_window(*_: Any) -> Any:
        raise AssertionError("a per-map value was computed while grounding a window")

    monkeypatch.setattr(feature_geometry, "_touching", computed_in_a_window)
    monkeypatch.setattr(features, "address", computed_in_a_window)


def _ground(stage: LocalGrounding, window: Window) -> None:
    result, _ = asyncio.run(stage.ground(window, RecordingState()))
    assert any(f.kind == "building" and f.osm_id for f in result.facts)


def test_the_map_is_prepared_when_the_stage_starts(monkeypatch: pytest.MonkeyPatch,
                                                   walk: list[Window]) -> None:
    stage = LocalGrounding(load_map(BUNDLED_MAP))  # a fresh map object: nothing cached yet
    _forbid_lazy_work(monkeypatch)
    _ground(stage, walk[0])


def test_a_replaced_map_is_prepared_before_it_is_swapped_in(
        monkeypatch: pytest.MonkeyPatch, walk: list[Window]) -> None:
    stage = LocalGrounding(load_map(BUNDLED_MAP))
    asyncio.run(stage.replace_map(gzip.decompress(BUNDLED_MAP.read_bytes()), "osm"))
    _forbid_lazy_work(monkeypatch)
    _ground(stage, walk[0])


def test_without_preparing_the_first_window_would_compute_them(
        monkeypatch: pytest.MonkeyPatch, walk: list[Window]) -> None:
    """The check above can fail: a map no stage prepared is computed on first use."""
    monkeypatch.setattr(feature_geometry, "prepare_map", lambda *_: None)
    monkeypatch.setattr("pgg.stages.prepare_map", lambda *_: None)
    stage = LocalGrounding(load_map(BUNDLED_MAP))
    _forbid_lazy_work(monkeypatch)
    with pytest.raises(AssertionError, match="computed while grounding"):
        _ground(stage, walk[0])
