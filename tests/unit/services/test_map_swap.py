"""Replacing a grounding stage's map: parsed in a child process (the service's GIL stays
free), bounded by the map-load settings, and the old map's heap released after the swap."""

from __future__ import annotations

import asyncio
import gzip
import weakref
from collections.abc import Callable
from typing import Any

import osmium
import pytest
from fastapi import FastAPI
from svc_helpers import AppClient

from pgg.errors import InvalidInput
from pgg.osm.isolated import MapLoadLimits
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.stages import LocalGrounding
from services.common.gc_tuning import after_map_swap
from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings
from services.grounding.app import create_app as grounding_app
from services.grounding.settings import GroundingSettings

Make = Callable[[FastAPI], AppClient]


def test_a_replacement_map_is_parsed_in_another_process(monkeypatch: pytest.MonkeyPatch,
                                                        vaduz: Any) -> None:
    """pyosmium's iteration holds the GIL: the service process must not parse."""
    stage = LocalGrounding(vaduz)

    def parsed_here(*_: Any, **__: Any) -> Any:
        raise AssertionError("the map was parsed in the service process")

    monkeypatch.setattr(osmium, "FileProcessor", parsed_here)
    with pytest.raises(AssertionError, match="parsed in the service process"):
        load_map(BUNDLED_MAP)  # the patch holds here
    info = asyncio.run(stage.replace_map(gzip.decompress(BUNDLED_MAP.read_bytes()), "osm"))
    assert info.buildings == len(vaduz.buildings) and info.source == "PUT /v1/maps (osm)"


def test_the_swap_hook_runs_once_the_old_map_is_gone() -> None:
    stage = LocalGrounding(load_map(BUNDLED_MAP))
    old = weakref.ref(stage.osm_map)
    calls: list[tuple[bool, int]] = []
    stage.on_map_swap = lambda: calls.append((old() is None, len(stage.osm_map.buildings)))
    with pytest.raises(InvalidInput):
        asyncio.run(stage.replace_map(b"<osm><broken", "osm"))
    assert calls == []  # nothing was swapped
    asyncio.run(stage.replace_map(BUNDLED_MAP.read_bytes(), "osm.gz"))
    assert calls == [(True, 310)]


def test_the_limits_reach_the_loader(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PGG_MAP_LOAD_TIMEOUT_S", "12.5")
    monkeypatch.setenv("PGG_MAP_LOAD_MAX_MEMORY_BYTES", "0")
    monkeypatch.setenv("PGG_MAX_MAP_DECOMPRESSED_BYTES", "12345")
    want = MapLoadLimits(timeout_s=12.5, max_memory_bytes=0, max_inflated_bytes=12345)
    assert GatewaySettings().pipeline_config().map_limits == want
    assert GroundingSettings().map_load_limits() == want


def _bomb(n_spaces: int) -> bytes:
    xml = (b'<osm version="0.6"><node id="1" lat="47.1" lon="9.5"/><node id="2" lat="47.1" '
           b'lon="9.5001"/><node id="3" lat="47.1001" lon="9.5001"/><way id="1"><nd ref="1"/>'
           b'<nd ref="2"/><nd ref="3"/><nd ref="1"/><tag k="building" v="yes"/></way>'
           + b" " * n_spaces + b"</osm>")
    return gzip.compress(xml)


@pytest.mark.parametrize("service", ["gateway", "grounding"])
def test_an_upload_that_inflates_past_the_limit_is_422(make_client: Make,
                                                       service: str) -> None:
    limit = 1_000_000
    app = (create_app(GatewaySettings(max_map_decompressed_bytes=limit)) if service == "gateway"
           else grounding_app(GroundingSettings(max_map_decompressed_bytes=limit)))
    api = make_client(app)
    before = api.get("/v1/maps").json()
    resp = api.request("PUT", "/v1/maps", params={"format": "osm.gz"},
                       content=_bomb(2 * limit))
    assert resp.status_code == 422, resp.text
    body = resp.json()
    assert body["field"] == "map" and "PGG_MAX_MAP_DECOMPRESSED_BYTES" in body["detail"]
    assert api.get("/v1/maps").json() == before
    stage = (app.state.pipeline.grounding if service == "gateway" else app.state.stage)
    assert stage.on_map_swap is after_map_swap  # the service releases the heap after a swap
