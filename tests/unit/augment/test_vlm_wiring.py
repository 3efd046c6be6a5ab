"""The augmentation stage with a VLM: the baseline source, the rewrite after it, the settings."""

from __future__ import annotations

import asyncio
import dataclasses
from typing import Any

import pytest
from augment_scene import BASELINE, COUNTS, FACTS, GOOD, VLM_SAYS, answer, window
from llm_server import ScriptedLlm, Step

from pgg.augment.llm import LlmSettings
from pgg.augment.template import complete_description, template_description
from pgg.augment.validate import check
from pgg.augment.vlm import VlmSettings
from pgg.schemas import Window
from pgg.stages import AugmentResponse, LocalAugmentation
from services.augmentation.app import create_app
from services.augmentation.settings import AugmentationSettings

BARE = window([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])  # frames 0, 2, 4 are shown
REWRITTEN = ("A person, Person_01, is walking at 5 km/h along a paved path, a sand footway, "
             "near a building, the Rathaus Vaduz, with three cars parked on the left.")


def vlm(base_url: str, **kw: Any) -> VlmSettings:
    base: dict[str, Any] = {"read_timeout_s": 0.3, "retries": 0, "deadline_s": 2.0}
    return dataclasses.replace(VlmSettings.vllm(base_url=base_url), **(base | kw))


def run(stage: LocalAugmentation, win: Window = BARE) -> AugmentResponse:
    async def go() -> AugmentResponse:
        try:
            return await stage.augment(win, list(FACTS), dict(COUNTS))
        finally:
            await stage.close()
    return asyncio.run(go())


def test_the_vlm_baseline_is_rewritten_by_the_llm(llm: ScriptedLlm) -> None:
    llm.push(VLM_SAYS, answer(REWRITTEN))
    done = run(LocalAugmentation(LlmSettings.vllm("m", llm.base_url), vlm=vlm(llm.base_url)))
    assert done.description == REWRITTEN
    assert (done.report.baseline, done.report.path, done.report.repairs) == ("vlm", "llm", 0)
    describe, rewrite = llm.seen
    assert len(describe.image_urls()) == 3 and rewrite.image_urls() == []
    assert VLM_SAYS in rewrite.body["messages"][1]["content"]  # the rewrite's baseline


def test_without_an_llm_the_vlm_baseline_is_completed_with_every_fact(
        llm: ScriptedLlm) -> None:
    llm.push(VLM_SAYS)
    done = run(LocalAugmentation(vlm=vlm(llm.base_url)))
    assert done.description == complete_description(VLM_SAYS, FACTS, COUNTS)
    assert check(done.description, FACTS, COUNTS, VLM_SAYS).ok
    assert (done.report.baseline, done.report.path, done.report.reason) == (
        "vlm", "template", "LLM disabled")


@pytest.mark.parametrize(("name", "script"), [
    ("500", [Step(status=500, body="boom")]),
    ("times out", [Step(content=VLM_SAYS, delay_s=0.5)]),
    ("garbage", ["```\n{}\n```"]),
])
def test_a_failed_vlm_leaves_no_baseline_and_a_complete_template(
        llm: ScriptedLlm, name: str, script: list[Step | str]) -> None:
    llm.push(*script)
    done = run(LocalAugmentation(vlm=vlm(llm.base_url)))
    assert done.description == template_description(FACTS, COUNTS), name
    assert check(done.description, FACTS, COUNTS).ok
    assert (done.report.baseline, done.report.path) == ("none", "template")
    # the VLM's failure is said, apart from a window that asked for no baseline
    assert (done.report.baseline_reason or "").startswith("VLM: "), name


def test_a_failed_vlm_then_the_llm_rewrites_without_a_baseline(llm: ScriptedLlm) -> None:
    llm.push(Step(status=503), answer(REWRITTEN))
    done = run(LocalAugmentation(LlmSettings.vllm("m", llm.base_url), vlm=vlm(llm.base_url)))
    assert (done.description, done.report.baseline, done.report.path) == (
        REWRITTEN, "none", "llm")
    assert (done.report.baseline_reason or "").startswith("VLM: ")
    assert "(none)" in llm.seen[1].body["messages"][1]["content"]


@pytest.mark.parametrize("llm_on", [False, True])
def test_a_window_with_a_description_never_calls_the_vlm(llm: ScriptedLlm,
                                                         llm_on: bool) -> None:
    llm.push(answer(GOOD))
    stage = LocalAugmentation(LlmSettings.vllm("m", llm.base_url) if llm_on else None,
                              vlm=vlm(llm.base_url))
    done = run(stage, window([0.0, 1.0, 2.0], description=BASELINE))
    assert (done.report.baseline, done.report.baseline_reason) == ("robot", None)
    assert len(llm.seen) == int(llm_on) and all(s.image_urls() == [] for s in llm.seen)


def test_a_window_without_images_never_calls_the_vlm(llm: ScriptedLlm) -> None:
    done = run(LocalAugmentation(vlm=vlm(llm.base_url)), window([0.0, 1.0], [None, None]))
    assert (done.report.baseline, llm.seen) == ("none", [])
    assert done.report.baseline_reason == "VLM: no frame has a JPEG or PNG left image"


def test_the_vlm_settings_come_from_pgg_vlm(monkeypatch: pytest.MonkeyPatch) -> None:
    assert AugmentationSettings().vlm_settings() is None
    monkeypatch.setenv("PGG_VLM_URL", "http://gpu:8000")
    monkeypatch.setenv("PGG_VLM_API_KEY", "k")
    monkeypatch.setenv("PGG_VLM_MAX_FRAMES", "2")
    s = AugmentationSettings().vlm_settings()
    assert s is not None
    assert (s.chat().url, s.model, s.api_key, s.max_frames) == (
        "http://gpu:8000/v1/chat/completions", "nvidia/Cosmos-Reason2-8B", "k", 2)
    monkeypatch.setenv("PGG_VLM_SERVER", "openwebui")
    monkeypatch.setenv("PGG_VLM_MODEL", "cosmos")
    s = AugmentationSettings().vlm_settings()
    assert s is not None and (s.chat().url, s.model) == (
        "http://gpu:8000/api/chat/completions", "cosmos")


def test_the_augmentation_service_describes_bare_windows(llm: ScriptedLlm,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import httpx

    monkeypatch.setenv("PGG_VLM_URL", llm.base_url)
    llm.push(VLM_SAYS)
    app = create_app(AugmentationSettings())
    body = {"window": BARE.model_dump(mode="json"), "facts": [], "counts": {"car": 2}}

    async def go() -> httpx.Response:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://testserver") as client:
            return await client.post("/v1/augment", json=body)
    resp = asyncio.run(go())
    assert resp.status_code == 200, resp.text
    assert resp.json() == {"description": f"{VLM_SAYS} The robot moves. In view: 2 cars.",
                           "report": {"path": "template", "repairs": 0, "repaired": [],
                                      "reason": "LLM disabled", "baseline": "vlm",
                                      "baseline_reason": None}}
    assert len(llm.seen[0].image_urls()) == 3
