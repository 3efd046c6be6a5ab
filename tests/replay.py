"""Windows grounded one after another from a fresh recording state (the tests' one
helper for replaying a recording through :func:`pgg.grounding.window.ground_window`)."""

from __future__ import annotations

from collections.abc import Iterable

from pgg.grounding import window as win
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import Window


def replay(windows: Iterable[Window], config: win.GroundingConfig | None = None,
           osm_map: OsmMap | None = None,
           ) -> tuple[win.RecordingState, list[win.WindowResult]]:
    """The final state and each window's result (default: the bundled map and config)."""
    osm_map = osm_map if osm_map is not None else load_map(BUNDLED_MAP)
    state = win.RecordingState()
    results = []
    for w in windows:
        result, state = win.ground_window(osm_map, w, state, config)
        results.append(result)
    return state, results
