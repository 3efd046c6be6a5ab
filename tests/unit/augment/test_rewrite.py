"""Checked rewriting end to end against the scripted loopback server.

Every scripted failure must still end in a complete, correct description
(verdict ok) with the right path label and repair count.
"""

from __future__ import annotations

import asyncio
import dataclasses
from typing import Any

import pytest
from augment_scene import BASELINE, COUNTS, DROPPED, FACTS, GOOD, INVENTED, NO_BUILDING, answer
from llm_server import ScriptedLlm, Step

from pgg.augment.llm import ChatClient, LlmSettings
from pgg.augment.rewrite import Augmented, AugmentSettings, augment
from pgg.augment.template import complete_description

TEMPLATE = complete_description(BASELINE, FACTS, COUNTS)
BROKEN = Step(content='{"description": "A person in a red')  # malformed structured answer


def settings(base_url: str, **kw: Any) -> LlmSettings:
    base: dict[str, Any] = {"read_timeout_s": 0.3, "retries": 1, "backoff_base_s": 0.01,
                            "backoff_max_s": 0.05}
    return dataclasses.replace(LlmSettings.vllm("m", base_url), **(base | kw))


def rewrite(llm: ScriptedLlm | None, policy: AugmentSettings | None = None,
            **kw: Any) -> Augmented:
    async def go() -> Augmented:
        if llm is None:
            return await augment(BASELINE, FACTS, COUNTS, None, policy)
        async with ChatClient(settings(llm.base_url, **kw)) as client:
            return await augment(BASELINE, FACTS, COUNTS, client, policy)
    return asyncio.run(go())


@pytest.mark.parametrize(("name", "script", "text", "path", "repairs", "requests"), [
    ("correct", [answer(GOOD)], GOOD, "llm", 0, 1),
    ("plain prose", [GOOD], GOOD, "llm", 0, 1),
    ("omits a fact", [answer(NO_BUILDING), answer(GOOD)], GOOD, "llm_repaired", 1, 2),
    ("invents a building", [answer(INVENTED), answer(GOOD)], GOOD, "llm_repaired", 1, 2),
    ("drops the baseline", [answer(DROPPED), answer(GOOD)], GOOD, "llm_repaired", 1, 2),
    ("malformed answer", [BROKEN, answer(GOOD)], GOOD, "llm_repaired", 1, 2),
    ("two repairs", [answer(NO_BUILDING), answer(INVENTED), answer(GOOD)], GOOD,
     "llm_repaired", 2, 3),
    ("never right", [answer(NO_BUILDING)] * 3, TEMPLATE, "template", 2, 3),
    ("malformed JSON body", [Step(body='{"choices": [')], TEMPLATE, "template", 0, 1),
    ("500 then succeeds", [Step(status=500, body="boom"), answer(GOOD)], GOOD, "llm", 0, 2),
    ("429 then succeeds", [Step(status=429, headers={"Retry-After": "0"}), answer(GOOD)],
     GOOD, "llm", 0, 2),
    ("429 throughout", [Step(status=429)] * 2, TEMPLATE, "template", 0, 2),
    ("times out once", [Step(content=answer(GOOD), delay_s=0.6), answer(GOOD)], GOOD, "llm",
     0, 2),
    ("times out", [Step(content=answer(GOOD), delay_s=0.6)] * 2, TEMPLATE, "template", 0, 2),
    ("down mid-repair", [answer(NO_BUILDING), Step(status=500), Step(status=500)], TEMPLATE,
     "template", 1, 3),
    ("rejects the request", [Step(status=400, body="no response_format")], TEMPLATE,
     "template", 0, 1),
])
def test_every_path_ends_in_a_correct_complete_description(
        llm: ScriptedLlm, name: str, script: list[Step | str], text: str, path: str,
        repairs: int, requests: int) -> None:
    llm.push(*script)
    out = rewrite(llm)
    assert out.verdict.ok, (name, out)
    assert (out.text, out.path, out.repairs) == (text, path, repairs), name
    assert len(llm.seen) == requests
    assert (out.reason is None) == (path != "template")


def test_the_repair_prompt_names_what_was_wrong(llm: ScriptedLlm) -> None:
    llm.push(answer(INVENTED.replace(", the Rathaus Vaduz", "")), answer(GOOD))
    out = rewrite(llm)
    assert out.path == "llm_repaired"
    assert out.repaired == ("building: Rathaus Vaduz", "name: Kunstmuseum")
    second = llm.seen[1].body["messages"]
    assert [m["role"] for m in second] == ["system", "user", "assistant", "user"]
    assert "missing, add it: building: Rathaus Vaduz" in second[-1]["content"]
    assert "remove it: name: Kunstmuseum" in second[-1]["content"]
    assert llm.seen[0].body["response_format"]["type"] == "json_schema"


def test_structured_output_can_be_turned_off(llm: ScriptedLlm) -> None:
    llm.push(GOOD)
    out = rewrite(llm, AugmentSettings(structured=False))
    assert out.path == "llm" and "response_format" not in llm.seen[0].body


def test_no_client_means_the_template() -> None:
    out = rewrite(None)
    assert (out.text, out.path, out.repairs, out.reason) == (
        TEMPLATE, "template", 0, "LLM disabled")
    assert out.verdict.ok


def test_the_deadline_bounds_a_slow_model(llm: ScriptedLlm) -> None:
    llm.push(Step(content=answer(GOOD), delay_s=1.0))
    out = rewrite(llm, AugmentSettings(deadline_s=0.2), read_timeout_s=5.0)
    assert out.path == "template" and out.verdict.ok
    assert out.reason is not None and "deadline" in out.reason


def test_the_circuit_opens_after_repeated_failures(llm: ScriptedLlm) -> None:
    async def go() -> list[Augmented]:
        out = []
        async with ChatClient(settings(llm.base_url, retries=0, breaker_failures=3,
                                       breaker_reset_s=60.0)) as client:
            for _ in range(5):
                out.append(await augment(BASELINE, FACTS, COUNTS, client))
        return out

    llm.push(*[Step(status=500, body="down")] * 3, answer(GOOD))
    results = asyncio.run(go())
    assert [r.path for r in results] == ["template"] * 5
    assert all(r.verdict.ok and r.text == TEMPLATE for r in results)
    assert len(llm.seen) == 3  # the last two never reached the server
    assert all(r.reason is not None and r.reason.startswith("CircuitOpen") for r in results[3:])


def test_deadline_overruns_open_the_circuit(llm: ScriptedLlm) -> None:
    """A model slower than the deadline but within its read timeout (or trickling bytes)
    fails every window at the deadline; those failures count, so the circuit opens and
    later windows fall back at once instead of each waiting out the deadline."""
    async def go() -> list[Augmented]:
        out = []
        async with ChatClient(settings(llm.base_url, read_timeout_s=5.0, breaker_failures=2,
                                       breaker_reset_s=60.0)) as client:
            for _ in range(4):
                out.append(await augment(BASELINE, FACTS, COUNTS, client,
                                         AugmentSettings(deadline_s=0.2)))
        return out

    llm.push(*[Step(content=answer(GOOD), delay_s=0.5)] * 4)
    results = asyncio.run(go())
    assert all(r.path == "template" and r.verdict.ok for r in results)
    assert len(llm.seen) == 2
    assert [r.reason is not None and r.reason.startswith("CircuitOpen") for r in results] == [
        False, False, True, True]


def test_an_overlong_description_is_refused_unchecked(llm: ScriptedLlm) -> None:
    long = GOOD + " A person walks." * 400
    llm.push(answer(long), answer(GOOD))
    out = rewrite(llm, AugmentSettings(max_chars=2000))
    assert (out.text, out.path, out.repairs) == (GOOD, "llm_repaired", 1)
    assert out.repaired == ("answer over 2000 characters",)
    echoed = llm.seen[1].body["messages"][-2]
    assert echoed["role"] == "assistant" and len(echoed["content"]) <= 2000


@pytest.mark.parametrize(("script", "policy", "kind"), [
    ([answer(GOOD)], None, "none"),
    ([answer(NO_BUILDING)] * 3, None, "check_failed"),
    ([Step(status=500)] * 2, None, "unavailable"),
    ([Step(status=400)], None, "rejected"),
    ([Step(content=answer(GOOD), delay_s=1.0)], AugmentSettings(deadline_s=0.1), "deadline"),
])
def test_each_fallback_has_a_metric_label(llm: ScriptedLlm, script: list[Step | str],
                                          policy: AugmentSettings | None, kind: str) -> None:
    from pgg.augment.rewrite import fallback_kind
    llm.push(*script)
    out = rewrite(llm, policy, read_timeout_s=5.0)
    assert fallback_kind(out.path, out.reason) == kind
    assert fallback_kind("template", rewrite(None).reason) == "disabled"
    assert fallback_kind("template", "CircuitOpen: LLM circuit open") == "circuit_open"


def test_an_answer_cut_at_max_tokens_is_not_taken(llm: ScriptedLlm) -> None:
    """A prose answer cut mid-word ("parked ne") may carry every fact and pass the check;
    the server said it stopped at the token cap, so it is re-asked, not returned."""
    import json
    cut = GOOD[:-5]
    llm.push(Step(body=json.dumps({"choices": [{"finish_reason": "length", "message": {
        "role": "assistant", "content": cut}}]})), answer(GOOD))
    out = rewrite(llm)
    assert (out.text, out.path, out.repaired) == (GOOD, "llm_repaired",
                                                  ("answer cut at max_tokens",))


def test_one_trial_call_while_the_circuit_is_half_open(llm: ScriptedLlm) -> None:
    """After the reset, one window tries the model; the windows that come while that
    trial runs fall back at once (they all waited out the deadline on a slow model)."""
    async def go() -> list[Augmented]:
        async with ChatClient(settings(llm.base_url, retries=0, read_timeout_s=5.0,
                                       breaker_failures=1, breaker_reset_s=0.2)) as client:
            policy = AugmentSettings(deadline_s=0.3)
            first = await augment(BASELINE, FACTS, COUNTS, client, policy)  # opens it
            await asyncio.sleep(0.25)
            rest = await asyncio.gather(*[augment(BASELINE, FACTS, COUNTS, client, policy)
                                          for _ in range(3)])
            return [first, *rest]

    llm.push(*[Step(content=answer(GOOD), delay_s=1.0)] * 4)
    results = asyncio.run(go())
    assert all(r.path == "template" and r.verdict.ok for r in results)
    assert len(llm.seen) == 2  # the first window and the one trial
    assert sorted(bool(r.reason and r.reason.startswith("CircuitOpen")) for r in results) == [
        False, False, True, True]
