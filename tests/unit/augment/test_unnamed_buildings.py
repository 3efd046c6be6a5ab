"""Buildings without a name: stated by address, else counted ("near 2 buildings").

On a map where most buildings carry no ``name`` (a suburb, most of OSM), a
description that names only named buildings says nothing of the buildings pgg
matched. The template, the fact sheet, the check and the prompt state them.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json

import pytest
from llm_server import ScriptedLlm

from pgg.augment.facts import fact_sheet
from pgg.augment.llm import ChatClient, LlmSettings
from pgg.augment.prompt import DEFAULT_PROMPT, load_prompt
from pgg.augment.rewrite import Augmented, AugmentSettings, augment
from pgg.augment.template import complete_description, template_description
from pgg.augment.validate import check
from pgg.schemas import Fact

PATH = Fact(kind="path", track_id="robot", osm_id="way/1", usage="footway", surface="gravel",
            name="Seeweiherweg")


def building(osm_id: str, *, name: str | None = None, address: str | None = None,
             probability: float = 0.95, track: str = "b") -> Fact:
    return Fact(kind="building", track_id=f"{track}{osm_id}", osm_id=f"way/{osm_id}", name=name,
                address=address, probability=probability)


NAMED = building("10", name="Rathaus Vaduz")
ADDRESSED = building("11", address="Städtle 32")
PLAIN = [building("12"), building("13"), building("12", track="c")]  # way/12 seen twice
UNSURE = building("14", probability=0.3)


@pytest.mark.parametrize(("facts", "text"), [
    ([PATH, PLAIN[0]],
     "The robot moves along a gravel footway (Seeweiherweg) near a building."),
    ([PATH, *PLAIN, UNSURE],  # two distinct OSM ids; the unsure one is left out
     "The robot moves along a gravel footway (Seeweiherweg) near 2 buildings."),
    ([PATH, ADDRESSED],
     "The robot moves along a gravel footway (Seeweiherweg) near Städtle 32."),
    ([PATH, NAMED, ADDRESSED, PLAIN[0]],
     "The robot moves along a gravel footway (Seeweiherweg) near Rathaus Vaduz, Städtle 32 "
     "and one other building."),
    ([PATH, NAMED, *PLAIN],
     "The robot moves along a gravel footway (Seeweiherweg) near Rathaus Vaduz and 2 other "
     "buildings."),
    ([PATH, building("15", name="O", address="Campus 1")],  # a name wins over the address
     "The robot moves along a gravel footway (Seeweiherweg) near Building O."),
    ([PATH, UNSURE],  # only an unsure building: none
     "The robot moves along a gravel footway (Seeweiherweg)."),
])
def test_the_template_states_every_matched_building(facts: list[Fact], text: str) -> None:
    assert template_description(facts) == text
    assert check(text, facts).ok, check(text, facts)


def test_the_nearest_addresses_are_stated_and_the_farther_ones_counted() -> None:
    street = [building(str(20 + i), address=f"Städtle {30 + i}").model_copy(
        update={"distance_m": d}) for i, d in enumerate([40.0, 12.0, None, 25.0, 8.0])]
    twin = street[0].model_copy(update={"osm_id": "way/99", "track_id": "t99",
                                        "address": "Städtle 31", "distance_m": 60.0})
    facts = [PATH, NAMED, *street, twin, PLAIN[0]]
    text = template_description(facts)
    # 8 m, 12 m (and its twin at 60 m: one address), 25 m; 40 m, unknown and way/12 counted
    assert text == ("The robot moves along a gravel footway (Seeweiherweg) near Rathaus Vaduz, "
                    "Städtle 31, Städtle 33, Städtle 34 and 3 other buildings.")
    sheet = fact_sheet(facts)
    assert sheet.buildings == ("Rathaus Vaduz", "Städtle 31", "Städtle 33", "Städtle 34")
    assert sheet.unnamed_buildings == 3
    assert set(sheet.building_places) == {"Städtle 31", "Städtle 33", "Städtle 34"}
    assert check(text, facts).ok


def test_the_sheet_carries_labels_and_the_unnamed_count() -> None:
    sheet = fact_sheet([PATH, NAMED, ADDRESSED, *PLAIN, UNSURE])
    assert sheet.buildings == ("Rathaus Vaduz", "Städtle 32")
    assert sheet.unnamed_buildings == 2
    assert fact_sheet([PATH, NAMED]).unnamed_buildings == 0


@pytest.mark.parametrize(("text", "missing", "foreign"), [
    ("A person walks near Städtle 32 and 2 other buildings.", [], []),
    ("A person walks near Städtle 32 and two other buildings.", [], []),
    ("A person walks near Städtle 32 and buildings.", ["unnamed buildings: 2"], []),
    ("A person walks near Städtle 32 and 3 other buildings.", ["unnamed buildings: 2"],
     ["number: 3"]),
    ("A person walks near 2 other buildings.", ["building: Städtle 32"], []),
    ("A person walks near Städtle 33 and 2 other buildings.", ["building: Städtle 32"],
     ["address: Städtle 33"]),  # a wrong house number is a foreign address
    # a wrong house number that is another fact's number (here the count 2) is foreign too
    ("A person walks near Städtle 32, Städtle 2, and 2 other buildings.", [],
     ["address: Städtle 2"]),
    ("A person walks near Städtle 2 and other buildings.", ["building: Städtle 32",
                                                            "unnamed buildings: 2"],
     []),  # (with the address Städtle 2 below) its number is no count of buildings
])
def test_the_check_wants_the_address_and_the_count(text: str, missing: list[str],
                                                   foreign: list[str]) -> None:
    two = building("19", address="Städtle 2")
    facts = [ADDRESSED, *PLAIN] + ([two] if "Städtle 2 " in text else [])
    verdict = check(text, facts)
    assert (verdict.missing, verdict.foreign) == (missing, foreign)


def test_the_complete_template_keeps_the_baseline_and_passes_the_check() -> None:
    baseline = "A person walks along an unpaved path near a building."
    facts = [PATH, ADDRESSED, *PLAIN]
    text = complete_description(baseline, facts, {})
    assert text == (baseline + " The robot moves along a gravel footway (Seeweiherweg) near "
                    "Städtle 32 and 2 other buildings.")
    assert check(text, facts, {}, baseline).ok


def _prompt_facts(version: str, facts: list[Fact]) -> dict[str, object]:
    _, user = load_prompt(version).messages("A path.", fact_sheet(facts))
    data: dict[str, object] = json.loads(user["content"].split("Facts (JSON):", 1)[1])
    return data


def test_prompt_v3_is_the_default_and_sends_addresses_and_the_count() -> None:
    assert DEFAULT_PROMPT == "augment_v3"
    prompt = load_prompt("augment_v3")
    assert prompt.unnamed and prompt.places and "unnamed_buildings" in prompt.system
    data = _prompt_facts("augment_v3", [PATH, ADDRESSED, *PLAIN])
    assert data["buildings"] == [{"name": "Städtle 32"}]
    assert data["unnamed_buildings"] == 2
    assert "unnamed_buildings" not in _prompt_facts("augment_v3", [PATH, ADDRESSED])
    for old in ("augment_v1", "augment_v2"):  # the JSON they were written for
        assert not load_prompt(old).unnamed
        assert "unnamed_buildings" not in _prompt_facts(old, [PATH, ADDRESSED, *PLAIN])


def test_older_prompts_are_checked_against_what_they_were_told(llm: ScriptedLlm) -> None:
    """v2 sends named buildings only: its answer is not asked for addresses or counts."""
    baseline = "A person walks along an unpaved path near a building."
    facts = [PATH, NAMED, ADDRESSED, *PLAIN]
    said = ("A person walks along an unpaved path, the gravel footway Seeweiherweg, near "
            "a building, the Rathaus Vaduz.")
    llm.push(json.dumps({"description": said}))

    async def go() -> Augmented:
        settings = dataclasses.replace(LlmSettings.vllm("m", llm.base_url), retries=0)
        async with ChatClient(settings) as client:
            return await augment(baseline, facts, {}, client,
                                 AugmentSettings(prompt_version="augment_v2"))

    out = asyncio.run(go())
    assert (out.text, out.path) == (said, "llm")
    sent = llm.seen[0].body["messages"][1]["content"]
    assert "Städtle 32" not in sent and "unnamed_buildings" not in sent
    assert fact_sheet(facts, unnamed=False).buildings == ("Rathaus Vaduz",)


def test_a_model_that_leaves_out_the_unnamed_buildings_is_asked_for_them(
        llm: ScriptedLlm) -> None:
    baseline = "A person walks along an unpaved path near a building."
    facts = [PATH, *PLAIN]
    short = baseline + " The path is the gravel footway Seeweiherweg."
    right = ("A person walks along an unpaved path, the gravel footway Seeweiherweg, "
             "near 2 buildings.")
    llm.push(json.dumps({"description": short}), json.dumps({"description": right}))

    async def go() -> Augmented:
        settings = dataclasses.replace(LlmSettings.vllm("m", llm.base_url), retries=0)
        async with ChatClient(settings) as client:
            return await augment(baseline, facts, {}, client)

    out = asyncio.run(go())
    assert (out.text, out.path, out.repairs) == (right, "llm_repaired", 1)
    repair = llm.seen[1].body["messages"][-1]["content"]
    assert "missing, add it: unnamed buildings: 2" in repair
    first_user = llm.seen[0].body["messages"][1]["content"]
    assert '"unnamed_buildings": 2' in first_user
