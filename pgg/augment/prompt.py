"""Versioned prompt files (``pgg/augment/prompts/<version>.txt``) and the messages built from them.

A prompt file has three sections, ``### system``, ``### user`` and ``### repair``;
placeholders ``{baseline}``, ``{facts_json}`` and ``{problems}`` are replaced
literally (no ``str.format``, so JSON braces in the text need no escaping).
A new wording is a new file (``augment_v2.txt``); a version once shipped is not
edited, so a description can always be traced to the prompt that produced it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

from pgg.augment.facts import FactSheet
from pgg.augment.validate import Verdict
from pgg.errors import NotFound

DEFAULT_PROMPT = "augment_v1"
ANSWER_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {"description": {"type": "string"}},
    "required": ["description"],
    "additionalProperties": False,
}
"""The JSON schema of the structured answer (sent as ``response_format``)."""
_SECTIONS = ("system", "user", "repair")


@dataclass(frozen=True)
class Prompt:
    """One prompt version: its three section templates."""

    version: str
    system: str
    user: str
    repair: str

    def messages(self, baseline: str | None, sheet: FactSheet) -> list[dict[str, str]]:
        """The first request: system rules, then the baseline and the facts as JSON."""
        user = (self.user.replace("{baseline}", (baseline or "").strip() or "(none)")
                .replace("{facts_json}", sheet.to_json()))
        return [{"role": "system", "content": self.system}, {"role": "user", "content": user}]

    def repair_message(self, verdict: Verdict, baseline: str | None) -> dict[str, str]:
        """The follow-up naming what the last answer got wrong."""
        return {"role": "user",
                "content": self.repair.replace("{problems}", problems(verdict, baseline))}


def problems(verdict: Verdict, baseline: str | None) -> str:
    """The verdict as a bullet list the model can act on."""
    lines = [f"- missing, add it: {m}" for m in verdict.missing]
    lines += [f"- not in the facts or the baseline, remove it: {f}" for f in verdict.foreign]
    if verdict.dropped_baseline:
        lines.append(f"- the baseline was dropped; keep what it says: {(baseline or '').strip()}")
    return "\n".join(lines) or "- the answer was not the requested JSON object"


@cache
def load_prompt(version: str = DEFAULT_PROMPT) -> Prompt:
    """Read ``prompts/<version>.txt`` shipped with the package.

    Raises:
        NotFound: no such version, or the file lacks one of the sections.
    """
    path = resources.files("pgg.augment").joinpath("prompts", f"{version}.txt")
    if not path.is_file():
        shipped = sorted(p.name.removesuffix(".txt") for p in
                         resources.files("pgg.augment").joinpath("prompts").iterdir()
                         if p.name.endswith(".txt"))
        raise NotFound(f"prompt {version!r} not found; shipped: {', '.join(shipped)}")
    sections: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("### "):
            current = sections.setdefault(line[4:].strip(), [])
        elif current is not None:
            current.append(line)
    absent = [s for s in _SECTIONS if s not in sections]
    if absent:
        raise NotFound(f"prompt {version!r} lacks section(s): {', '.join(absent)}")
    text = {s: "\n".join(sections[s]).strip() for s in _SECTIONS}
    return Prompt(version=version, **text)


def parse_answer(content: str) -> str | None:
    """The description in a model answer, or None when it is not usable.

    Accepts the requested ``{"description": ...}`` object (also inside a Markdown
    code fence, as small models like to write it) or, failing that, plain prose;
    an answer that looks like JSON but is not the object is refused.
    """
    text = content.strip()
    if text.startswith("```"):
        text = text.strip("`").removeprefix("json").strip()
    if text.startswith(("{", "[")):
        try:
            data = json.loads(text)
        except ValueError:
            return None
        value = data.get("description") if isinstance(data, dict) else None
        return value.strip() if isinstance(value, str) and value.strip() else None
    return text or None
