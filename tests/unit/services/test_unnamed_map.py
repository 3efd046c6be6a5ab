"""A map whose buildings have no names (a Nuremberg suburb): the descriptions still state
the buildings pgg matched, by address where one is tagged, else as a number."""

from __future__ import annotations

import asyncio
import gzip
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from pgg.augment.validate import check
from pgg.osm import load_map
from pgg.pipeline import LocalGrounding, Pipeline
from pgg.schemas import GroundedResult
from pgg.sim import ScenarioConfig, simulate
from pgg.state import MemoryStore

NUREMBERG = (Path(__file__).resolve().parents[2] / "data" / "osm"
             / "nuremberg_laufamholzstrasse.osm.gz")


def _raw_buildings() -> dict[str, dict[str, str]]:
    """Tags of every building way in the raw file (ElementTree, not pgg's loader)."""
    root = ET.fromstring(gzip.decompress(NUREMBERG.read_bytes()))
    out = {}
    for way in root.iter("way"):
        tags = {str(t.get("k")): str(t.get("v")) for t in way.iter("tag")}
        if "building" in tags:
            out[f"way/{way.get('id')}"] = tags
    return out


def test_unnamed_buildings_are_described_by_address_or_number() -> None:
    osm_map = load_map(NUREMBERG)
    recording = simulate(osm_map, ScenarioConfig(), seed=2, minutes=1.0)
    pipe = Pipeline(MemoryStore(), LocalGrounding(osm_map))

    async def run() -> list[GroundedResult]:
        out = []
        for window in recording.windows:
            done = await pipe.submit(window)
            out.append(GroundedResult.model_validate_json(done.body))
        return out

    results = asyncio.run(run())
    raw = _raw_buildings()
    truth = {t["window_id"]: set(t["buildings_visible"]) for t in recording.truth}
    stated = seen = matched = right = 0
    addressed: set[str] = set()
    for result in results:
        sure = {f.osm_id: f for f in result.facts if f.kind == "building" and f.osm_id
                and (f.probability or 0.0) >= 0.5}
        for osm_id, fact in sure.items():
            tags = raw[osm_id]
            assert fact.name is None
            want = (f"{tags['addr:street']} {tags['addr:housenumber']}"
                    if "addr:housenumber" in tags else None)
            assert fact.address == want, osm_id
            if want:
                addressed.add(want)
                assert want in result.description
            for alt in fact.evidence:  # the alternatives carry theirs too
                tags_alt = raw[alt.osm_id]
                assert alt.address == (
                    f"{tags_alt['addr:street']} {tags_alt['addr:housenumber']}"
                    if "addr:housenumber" in tags_alt else None)
        matched += len(sure)
        right += len(sure.keys() & truth[result.window_id])
        unnamed = len([f for f in sure.values() if not f.address])
        if unnamed:
            seen += 1
            phrase = "a building" if unnamed == 1 else f"{unnamed} buildings"
            other = "one other building" if unnamed == 1 else f"{unnamed} other buildings"
            stated += bool(re.search(rf"near .*({re.escape(phrase)}|{re.escape(other)})\.",
                                     result.description))
        verdict = check(result.description, result.facts, result.counts)
        # the template names one path (the robot's); the buildings it must state all
        assert not [m for m in verdict.missing if m.startswith(("building", "unnamed"))]
        assert not verdict.foreign, result.description
    assert seen >= 10 and stated == seen  # every window with an unnamed match says so
    assert addressed  # seed 2 passes an addressed building (Vorrastraße 3)
    assert right / matched >= 0.9  # and what it states is what the robot saw
