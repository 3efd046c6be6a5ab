"""The complete template and the versioned prompt."""

from __future__ import annotations

import json

import pytest
from augment_scene import BASELINE, COUNTS, FACTS, answer

from pgg.augment.facts import fact_sheet
from pgg.augment.prompt import ANSWER_SCHEMA, load_prompt, parse_answer, problems
from pgg.augment.template import complete_description, template_description, usage_words
from pgg.augment.validate import Verdict, check
from pgg.errors import NotFound
from pgg.schemas import Fact

MANY = [
    Fact(kind="person", track_id="Person_01", speed_kmh=5.04),
    Fact(kind="person", track_id="Person_02", speed_kmh=3.2),
    Fact(kind="person", track_id="Person_03"),
    Fact(kind="path", track_id="robot", osm_id="way/3", usage="footway", surface="sand"),
    Fact(kind="path", track_id="t9", osm_id="way/4", usage="cycleway", surface="asphalt"),
    Fact(kind="path", track_id="t8", osm_id="way/5", usage="living_street"),
    Fact(kind="building", track_id="b1", osm_id="way/6", name="Rathaus Vaduz"),
    Fact(kind="building", track_id="b2", osm_id="way/7", name="A"),
]


@pytest.mark.parametrize(("baseline", "facts", "counts"), [
    (BASELINE, FACTS, COUNTS),
    ("Three people cross a square", MANY, {"car": 16, "dog": 1, "traffic_light": 2}),
    (None, MANY, {}),
    ("", [], {}),
])
def test_complete_description_states_every_fact(baseline: str | None, facts: list[Fact],
                                                 counts: dict[str, int]) -> None:
    text = complete_description(baseline, facts, counts)
    assert check(text, facts, counts, baseline).ok, text
    assert text.startswith((baseline or "").strip())


def test_complete_description_adds_the_other_paths_to_the_template() -> None:
    text = complete_description("Three people cross a square", MANY, {"car": 16})
    assert text == ("Three people cross a square. " + template_description(MANY, {"car": 16})
                    + " Also nearby: an asphalt cycleway, a living street.")


def test_the_prompt_carries_baseline_and_facts_as_json() -> None:
    prompt = load_prompt("augment_v1")
    system, user = prompt.messages(BASELINE, fact_sheet(FACTS, COUNTS))
    assert system["role"] == "system" and "Person_01" in system["content"]
    assert BASELINE in user["content"]
    facts = json.loads(user["content"].split("Facts (JSON):", 1)[1])
    assert facts == {
        "buildings": [{"name": "Rathaus Vaduz"}],  # "Post" is below MIN_PROBABILITY
        "paths": [{"usage": "footway", "surface": "sand", "name": "Städtle",
                   "robot_on_it": True}],
        "persons": [{"pseudonym": "Person_01", "speed_kmh": 5}],
        "counts": {"car": 3},
    }


def test_a_placeholder_in_the_baseline_stays_the_robots_text() -> None:
    """The robot's description is text, not template: "{facts_json}" in it was replaced
    by the facts (after the baseline went in), so the prompt carried them twice."""
    baseline = "A robot says {facts_json} and {baseline}."
    _, user = load_prompt().messages(baseline, fact_sheet(FACTS, COUNTS))
    assert baseline in user["content"]
    assert user["content"].count('"pseudonym"') == 1


def test_the_repair_prompt_names_each_problem() -> None:
    verdict = Verdict(ok=False, missing=["building: Rathaus Vaduz"], foreign=["name: Kunsthaus"],
                      dropped_baseline=True)
    text = load_prompt().repair_message(verdict, BASELINE)["content"]
    assert "- missing, add it: building: Rathaus Vaduz" in text
    assert "remove it: name: Kunsthaus" in text
    assert BASELINE in text
    assert problems(Verdict(ok=False), None) == "- the answer was not the requested JSON object"


def test_an_unknown_prompt_version_lists_the_shipped_ones() -> None:
    with pytest.raises(NotFound, match="augment_v1"):
        load_prompt("augment_v0")


@pytest.mark.parametrize(("content", "expected"), [
    (answer("Person_01 walks."), "Person_01 walks."),
    ("```json\n" + answer("Person_01 walks.") + "\n```", "Person_01 walks."),
    ("Person_01 walks.", "Person_01 walks."),
    ('{"description": "Person_01 wa', None),
    ('{"text": "Person_01 walks."}', None),
    ('["Person_01 walks."]', None),
    ("", None),
])
def test_parse_answer(content: str, expected: str | None) -> None:
    assert parse_answer(content) == expected


def test_answer_schema_is_an_object_with_a_description() -> None:
    assert ANSWER_SCHEMA["required"] == ["description"]


@pytest.mark.parametrize(("usage", "words"), [
    ("service", "service road"), ("residential", "residential street"),
    ("pedestrian", "pedestrian street"), ("footway", "footway"),
    ("living_street", "living street"), ("primary_link", "primary link"), (None, "path"),
])
def test_usage_words(usage: str | None, words: str) -> None:
    assert usage_words(usage) == words


def test_a_service_way_reads_as_a_service_road_and_the_check_asks_for_it() -> None:
    facts = [Fact(kind="path", track_id="robot", osm_id="way/9", usage="service",
                  surface="asphalt", name="Marktgass")]
    text = template_description(facts, {})
    assert "asphalt service road (Marktgass)" in text, text
    assert check(text, facts, {}, None).ok
    assert not check(text.replace("service road", "service"), facts, {}, None).ok
