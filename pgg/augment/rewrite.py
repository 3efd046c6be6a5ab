"""Checked LLM rewriting: ask, check, re-prompt with what is wrong, else the template.

:func:`augment` never raises for an LLM failure: a server that is down, slow,
refusing, disabled (``client=None``) or behind an open circuit, and an answer
that still fails the check after the repairs, all end in the deterministic
:func:`~pgg.augment.template.complete_description`, which keeps the baseline and
states every fact by construction. The result says which path produced the text.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from pgg.augment.facts import fact_sheet
from pgg.augment.llm import ChatClient
from pgg.augment.prompt import ANSWER_SCHEMA, DEFAULT_PROMPT, load_prompt, parse_answer
from pgg.augment.template import complete_description
from pgg.augment.validate import Verdict, check
from pgg.errors import PggError
from pgg.schemas import Fact

AugmentPath = Literal["llm", "llm_repaired", "template"]
Fallback = Literal["none", "disabled", "deadline", "circuit_open", "unavailable", "rejected",
                   "check_failed", "error"]
"""Why the template answered, as a metric label: ``none`` on an LLM path."""
_DEADLINE = "LLM exceeded the "
_CHECK_FAILED = "LLM answer failed the check"
_DISABLED = "LLM disabled"


def fallback_kind(path: str, reason: str | None) -> Fallback:
    """The :data:`Fallback` of a report's ``path`` and ``reason`` (a bounded label set for
    metrics; the reason itself holds URLs and server text)."""
    if path != "template":
        return "none"
    if reason is None or reason == _DISABLED:
        return "disabled"
    if reason.startswith(_DEADLINE):
        return "deadline"
    if reason.startswith(_CHECK_FAILED):
        return "check_failed"
    kind = reason.split(":", 1)[0]
    return {"CircuitOpen": "circuit_open", "UpstreamUnavailable": "unavailable",
            "InvalidInput": "rejected"}.get(kind, "error")  # type: ignore[return-value]


@dataclass(frozen=True)
class AugmentSettings:
    """How hard to try before falling back.

    Args:
        max_repairs: re-prompts after a failed check (the paper's errors are
            mostly single omissions; one or two repairs fix most, each costs
            a full generation).
        deadline_s: budget for the whole LLM exchange, repairs included; past
            it the template answers, so a slow model never stalls a window.
        structured: request the JSON-schema answer (``response_format``); turn
            off for servers or models that reject it.
        prompt_version: which ``prompts/<version>.txt`` to use.
        max_chars: longest description taken from the model (characters); a
            longer one is refused unchecked and re-prompted. A description is a
            few hundred characters, a robot's baseline at most 4,000 (the window
            limit), so twice that leaves room for the facts; the check runs on the
            event loop, where the deadline cannot interrupt it (tens of ms here).
    """

    max_repairs: int = 2
    deadline_s: float = 60.0
    structured: bool = True
    prompt_version: str = DEFAULT_PROMPT
    max_chars: int = 8000


@dataclass(frozen=True)
class Augmented:
    """A checked description.

    Attributes:
        text: the description returned to the user.
        path: ``"llm"`` (first answer passed), ``"llm_repaired"`` (passed after
            ``repairs`` re-prompts) or ``"template"`` (the fallback).
        repairs: re-prompts sent (also when they did not help).
        verdict: the check of ``text``.
        repaired: the items the failed checks named (what the repairs addressed).
        reason: why the template was used (None on an LLM path).
    """

    text: str
    path: AugmentPath
    repairs: int
    verdict: Verdict
    repaired: tuple[str, ...] = field(default_factory=tuple)
    reason: str | None = None


@dataclass
class _Progress:
    repairs: int = 0
    repaired: list[str] = field(default_factory=list)
    reason: str = _CHECK_FAILED


async def augment(baseline: str | None, facts: Sequence[Fact], counts: Mapping[str, int] | None,
                  client: ChatClient | None,
                  settings: AugmentSettings | None = None) -> Augmented:
    """Rewrite ``baseline`` with the window's facts, checked; never raises for LLM failures.

    Args:
        baseline: the robot's or VLM's description (None when the window has none).
        facts: grounded facts of the window.
        counts: unique tracks per counted class.
        client: the LLM; None disables it (template only).
        settings: repair and deadline policy.
    """
    settings = settings or AugmentSettings()
    counts = dict(counts or {})
    sheet = fact_sheet(facts, counts)
    progress = _Progress()
    if client is not None:
        try:
            async with asyncio.timeout(settings.deadline_s):
                done = await _ask(baseline, facts, counts, client, settings, progress)
            if done is not None:
                return done
        except TimeoutError:
            # cancelled inside complete(), which counts only its own failures: a model
            # that never finishes (or trickles bytes under the read timeout) must open
            # the circuit too, or every window waits out the whole deadline
            client.breaker.record_failure()
            progress.reason = f"{_DEADLINE}{settings.deadline_s:g} s deadline"
        except PggError as exc:  # UpstreamUnavailable, CircuitOpen, InvalidInput, NotFound
            progress.reason = f"{type(exc).__name__}: {exc.message}"
    else:
        progress.reason = _DISABLED
    text = complete_description(baseline, facts, counts)
    return Augmented(text=text, path="template", repairs=progress.repairs,
                     verdict=check(text, sheet, baseline=baseline),
                     repaired=tuple(dict.fromkeys(progress.repaired)), reason=progress.reason)


async def _ask(baseline: str | None, facts: Sequence[Fact], counts: dict[str, int],
               client: ChatClient, settings: AugmentSettings,
               progress: _Progress) -> Augmented | None:
    prompt = load_prompt(settings.prompt_version)
    sheet = fact_sheet(facts, counts, unnamed=prompt.unnamed)  # what this version is told
    messages = prompt.messages(baseline, sheet)
    schema = ANSWER_SCHEMA if settings.structured else None
    for attempt in range(settings.max_repairs + 1):
        answer = await client.completion(messages, json_schema=schema)
        content = answer.text
        text = parse_answer(content)
        too_long = text is not None and len(text) > settings.max_chars
        cut = answer.truncated and text is not None  # cut JSON does not parse anyway
        verdict = (check(text, sheet, baseline=baseline)
                   if text is not None and not too_long and not cut else Verdict(ok=False))
        if verdict.ok and text is not None:
            return Augmented(text=text, path="llm" if attempt == 0 else "llm_repaired",
                             repairs=attempt, verdict=verdict,
                             repaired=tuple(dict.fromkeys(progress.repaired)))
        progress.repaired += [*verdict.missing, *verdict.foreign] + (
            ["baseline dropped"] if verdict.dropped_baseline else []) + (
            ["answer not the requested JSON"] if text is None else []) + (
            [f"answer over {settings.max_chars} characters"] if too_long else []) + (
            ["answer cut at max_tokens"] if cut else [])
        if attempt == settings.max_repairs:
            break
        messages = [*messages, {"role": "assistant", "content": content[:settings.max_chars]},
                    prompt.repair_message(verdict, baseline)]
        progress.repairs += 1
    progress.reason = f"{_CHECK_FAILED} after {progress.repairs} repairs"
    return None
