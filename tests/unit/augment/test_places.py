"""Distance and direction of each object: the sectors, the prompt JSON, the number rule."""

from __future__ import annotations

import asyncio
import json
import math

import pytest
from augment_scene import BASELINE, COUNTS, FACTS, GOOD, answer
from llm_server import ScriptedLlm

from pgg.augment.facts import Place, direction_word, fact_sheet
from pgg.augment.llm import ChatClient, LlmSettings
from pgg.augment.prompt import load_prompt
from pgg.augment.rewrite import Augmented, augment
from pgg.augment.validate import check
from pgg.schemas import Fact

# FACTS with places: the building at 41.6 m ahead-left (and again, farther, as a second
# track), the robot's path under it, the person 7.4 m to the right
PLACED = [
    FACTS[0].model_copy(update={"distance_m": 7.4, "bearing_deg": -80.0}),
    FACTS[1].model_copy(update={"distance_m": 0.3, "bearing_deg": 10.0}),
    FACTS[2].model_copy(update={"distance_m": 41.6, "bearing_deg": 30.0}),
    Fact(kind="building", track_id="b3", osm_id="way/7", name="Rathaus Vaduz", probability=0.8,
         distance_m=55.0, bearing_deg=40.0),
    FACTS[3],
]


@pytest.mark.parametrize(("bearing", "word"), [
    (0.0, "ahead"), (22.4, "ahead"), (22.5, "ahead-left"), (67.4, "ahead-left"),
    (67.5, "left"), (90.0, "left"), (112.5, "behind-left"), (157.4, "behind-left"),
    (157.5, "behind"), (180.0, "behind"), (-179.9, "behind"), (-157.6, "behind"),
    (-157.5, "behind-right"), (-112.6, "behind-right"), (-112.5, "right"), (-90.0, "right"),
    (-67.5, "ahead-right"), (-22.6, "ahead-right"), (-22.5, "ahead"),
    (360.0, "ahead"), (-270.0, "left"),  # wrapped
    (None, None), (math.nan, None), (math.inf, None),
])
def test_direction_sectors(bearing: float | None, word: str | None) -> None:
    assert direction_word(bearing) == word


def test_the_sheet_places_each_object_by_its_nearest_fact() -> None:
    sheet = fact_sheet(PLACED, COUNTS)
    assert sheet.building_places == {"Rathaus Vaduz": Place(42, "ahead-left")}
    assert sheet.paths[0].place == Place(0, None)  # under the robot: no direction
    assert sheet.persons[0].place == Place(7, "right")
    assert sheet.distances_m() == {0, 7, 42}
    assert fact_sheet(FACTS, COUNTS).distances_m() == set()  # no places known


def _prompt_facts(version: str, facts: list[Fact]) -> dict[str, object]:
    _, user = load_prompt(version).messages(BASELINE, fact_sheet(facts, COUNTS))
    data: dict[str, object] = json.loads(user["content"].split("Facts (JSON):", 1)[1])
    return data


def test_prompt_v2_carries_distance_and_direction() -> None:
    assert "distance_m" in load_prompt("augment_v2").system
    assert _prompt_facts("augment_v2", PLACED) == {
        "buildings": [{"name": "Rathaus Vaduz", "distance_m": 42, "direction": "ahead-left"}],
        "paths": [{"usage": "footway", "surface": "sand", "name": "Städtle",
                   "robot_on_it": True, "distance_m": 0}],
        "persons": [{"pseudonym": "Person_01", "speed_kmh": 5, "distance_m": 7,
                     "direction": "right"}],
        "counts": {"car": 3},
    }


def test_unknown_places_and_prompt_v1_add_nothing() -> None:
    v1 = _prompt_facts("augment_v1", PLACED)
    assert v1 == _prompt_facts("augment_v2", list(FACTS))  # the JSON v1 was written for
    assert "distance_m" not in json.dumps(v1)
    assert not load_prompt("augment_v1").places and load_prompt("augment_v2").places


STATED = GOOD + " The Rathaus Vaduz stands 42 m ahead, Person_01 is 7 m away."


@pytest.mark.parametrize(("text", "foreign"), [
    (STATED, []),                                           # the facts' rounded distances
    (STATED.replace("42 m", "42m"), []),
    (STATED.replace("42 m", "42 metres"), []),
    (GOOD + " Person_01 is seven metres away.", []),
    (STATED.replace("42 m", "120 m"), ["distance: 120 m"]),  # invented
    (STATED.replace("42 m", "120m"), ["distance: 120 m"]),
    (STATED.replace("42 m", "41.6 m"), ["distance: 41.6 m"]),  # not as the prompt gave it
    (STATED.replace("42 m", "3 m"), ["distance: 3 m"]),      # a count is no distance
    (GOOD + " It is 55 m away.", ["distance: 55 m"]),         # the farther track: not stated
])
def test_a_stated_distance_must_be_a_fact(text: str, foreign: list[str]) -> None:
    v = check(text, PLACED, COUNTS, BASELINE)
    assert v.foreign == foreign and v.ok == (not foreign), v


def test_without_places_a_distance_is_foreign() -> None:
    assert check(STATED, FACTS, COUNTS, BASELINE).foreign == ["distance: 42 m", "distance: 7 m"]


def test_the_rewrite_accepts_a_stated_distance_and_repairs_an_invented_one(
        llm: ScriptedLlm) -> None:
    async def go() -> Augmented:
        async with ChatClient(LlmSettings.vllm("m", llm.base_url)) as client:
            return await augment(BASELINE, PLACED, COUNTS, client)

    llm.push(answer(STATED))
    assert asyncio.run(go()).path == "llm"
    llm.reset()
    llm.push(answer(STATED.replace("42 m", "120 m")), answer(STATED))
    done = asyncio.run(go())
    assert (done.path, done.text, done.repaired) == ("llm_repaired", STATED,
                                                     ("distance: 120 m",))
    repair = llm.seen[1].body["messages"][-1]["content"]
    assert "remove it: distance: 120 m" in repair
