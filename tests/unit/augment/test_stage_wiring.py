"""The pipeline's augmentation stage uses the checked LLM path when PGG_LLM_URL is set."""

from __future__ import annotations

import asyncio
import re

import pytest
from augment_scene import BASELINE, COUNTS, FACTS, GOOD, INVENTED, answer
from llm_server import ScriptedLlm

from pgg.augment.template import template_description
from pgg.schemas import Window
from pgg.stages import AugmentResponse, LocalAugmentation
from services.augmentation.settings import AugmentationSettings
from services.gateway.settings import GatewaySettings


def _window() -> Window:
    return Window.model_validate({
        "robot_id": "r", "recording_id": "rec", "window_id": "rec/0", "seq": 0,
        "t_start_s": 0.0, "t_end_s": 3.0,
        "camera": {"width_px": 100, "height_px": 100, "fx_px": 50.0, "fy_px": 50.0,
                   "cx_px": 50.0, "cy_px": 50.0},
        "frames": [{"t_s": 0.0, "pose": {"lat_deg": 47.14, "lon_deg": 9.52}}],
        "description": BASELINE})


def _run(stage: LocalAugmentation) -> str:
    return _report(stage).description


def _report(stage: LocalAugmentation) -> AugmentResponse:
    async def go() -> AugmentResponse:
        try:
            return await stage.augment(_window(), list(FACTS), dict(COUNTS))
        finally:
            await stage.close()
    return asyncio.run(go())


def test_no_llm_configured_is_the_template() -> None:
    settings = GatewaySettings()
    assert settings.llm_settings() is None
    assert _run(LocalAugmentation(settings.llm_settings())) == \
        template_description(list(FACTS), dict(COUNTS))


@pytest.mark.parametrize("server", ["openai", "openwebui"])
def test_llm_answer_is_used_and_checked(llm: ScriptedLlm, server: str,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PGG_LLM_URL", llm.base_url)
    monkeypatch.setenv("PGG_LLM_SERVER", server)
    monkeypatch.setenv("PGG_LLM_API_KEY", "k")
    llm.push(answer(INVENTED), answer(GOOD))  # a foreign building, then repaired
    done = _report(LocalAugmentation(AugmentationSettings().llm_settings()))
    assert done.description == GOOD
    assert (done.report.path, done.report.repairs, done.report.baseline) == (
        "llm_repaired", 1, "robot")
    assert done.report.repaired, "the repaired items are reported"
    paths = {seen.path for seen in llm.seen}
    assert paths == {"/api/chat/completions" if server == "openwebui"
                     else "/v1/chat/completions"}


def test_the_llm_deadline_is_a_setting(llm: ScriptedLlm, monkeypatch: pytest.MonkeyPatch) -> None:
    """PGG_LLM_DEADLINE_S bounds the rewrite (it was fixed at 60 s, past any stage timeout)."""
    from llm_server import Step
    monkeypatch.setenv("PGG_LLM_URL", llm.base_url)
    monkeypatch.setenv("PGG_LLM_DEADLINE_S", "0.3")
    llm.push(Step(content=answer(GOOD), delay_s=2.0))
    cfg = AugmentationSettings()
    done = _report(LocalAugmentation(cfg.llm_settings(), cfg.augment_settings()))
    assert done.report.path == "template"
    assert done.report.reason == "LLM exceeded the 0.3 s deadline"


@pytest.mark.parametrize("url", ["ftp://llm.lan", "ollama:11434", "http://", "http://llm:99999",
                                 "http://llm/?api-version=1", "llm.lan"])
@pytest.mark.parametrize("setting", ["PGG_LLM_URL", "PGG_VLM_URL"])
def test_an_uncallable_model_url_fails_at_start_up_naming_the_setting(
        url: str, setting: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # before, it was taken and every window's rewrite failed with the template's reason
    monkeypatch.setenv(setting, url)
    for settings in (GatewaySettings, AugmentationSettings):
        with pytest.raises(ValueError, match=re.escape(f"{setting}='{url}'")):
            settings()


@pytest.mark.parametrize("url", ["http://ollama:11434", "https://llm.lan/v", "http://[::1]:8000"])
def test_a_model_url_with_a_host_is_taken(url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PGG_LLM_URL", url)
    monkeypatch.setenv("PGG_VLM_URL", url)
    settings = GatewaySettings()
    assert settings.llm_settings() is not None and settings.vlm_settings() is not None


@pytest.mark.parametrize(("value", "sent"), [(None, True), ("false", False), ("true", True)])
def test_structured_answers_are_a_setting(llm: ScriptedLlm, value: str | None, sent: bool,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """PGG_LLM_STRUCTURED=false leaves ``response_format`` out, for a server that refuses
    it (every window's rewrite was the template there); the prompt asks for the JSON."""
    monkeypatch.setenv("PGG_LLM_URL", llm.base_url)
    if value is not None:
        monkeypatch.setenv("PGG_LLM_STRUCTURED", value)
    llm.push(answer(GOOD))
    cfg = AugmentationSettings()
    done = _report(LocalAugmentation(cfg.llm_settings(), cfg.augment_settings()))
    assert (done.description, done.report.path) == (GOOD, "llm")
    assert [("response_format" in seen.body) for seen in llm.seen] == [sent]
