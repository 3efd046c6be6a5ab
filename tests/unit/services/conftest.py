"""Fixtures for the service tests: in-process app clients, the bundled map, a walk."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
from fastapi import FastAPI
from svc_helpers import AppClient

from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import Window
from pgg.sim.walk import WalkConfig, walk_windows


@pytest.fixture
def make_client() -> Iterator[Callable[[FastAPI], AppClient]]:
    clients: list[AppClient] = []

    def make(app: FastAPI) -> AppClient:
        clients.append(AppClient(app))
        return clients[-1]

    yield make
    for c in clients:
        c.close()


@pytest.fixture(scope="session")
def vaduz() -> OsmMap:
    return load_map(BUNDLED_MAP)


@pytest.fixture(scope="session")
def walk(vaduz: OsmMap) -> list[Window]:
    windows, _ = walk_windows(vaduz, WalkConfig(n_windows=4))
    return windows
