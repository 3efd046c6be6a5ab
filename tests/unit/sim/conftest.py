"""Shared simulated recordings (module-scoped: simulating costs ~1 s per minute)."""

from __future__ import annotations

import pytest

from pgg.osm import BUNDLED_MAP, OsmMap, load_map
from pgg.sim import Recording, ScenarioConfig, simulate


@pytest.fixture(scope="session")
def vaduz() -> OsmMap:
    return load_map(BUNDLED_MAP)


@pytest.fixture(scope="session")
def noisy(vaduz: OsmMap) -> Recording:
    return simulate(vaduz, ScenarioConfig(), seed=3, minutes=1.0)


@pytest.fixture(scope="session")
def exact(vaduz: OsmMap) -> Recording:
    return simulate(vaduz, ScenarioConfig.noiseless(path_box="centroid"), seed=5, minutes=1.5)
