"""Versioned prompt files (``pgg/augment/prompts/<version>.txt``) and the messages built from them.

A rewrite prompt file has three sections, ``### system``, ``### user`` and
``### repair``; placeholders ``{baseline}``, ``{facts_json}`` and ``{problems}``
are replaced literally (no ``str.format``, so JSON braces in the text need no
escaping). An optional ``### options`` section holds ``key: value`` lines; the
one key so far is ``places: yes`` (the facts JSON then carries each object's
``distance_m`` and ``direction``, see :meth:`FactSheet.to_json`) and ``unnamed:
yes`` (it carries addresses as building names and ``unnamed_buildings``), so an
older version keeps receiving, and is checked against, exactly the JSON it was
written for.

A new wording is a new file (``augment_v2.txt``); a version once shipped is not
edited, so a description can always be traced to the prompt that produced it.
The VLM's describe prompts (``describe_v1.txt``) live in the same folder and are
read by :func:`read_sections`.

==============  ==========================================================
version         what changed
==============  ==========================================================
``augment_v1``  the paper's rules: keep the baseline, state every fact
``augment_v2``  adds ``distance_m`` / ``direction`` per object and
                how to use them to attach facts; a stated distance must be
                the given number
``augment_v3``  (default) v2 plus buildings without a name: by address, and
                ``unnamed_buildings`` stated as a number of buildings
==============  ==========================================================
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

from pgg.augment.facts import FactSheet
from pgg.augment.validate import Verdict
from pgg.errors import NotFound

DEFAULT_PROMPT = "augment_v3"
ANSWER_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {"description": {"type": "string"}},
    "required": ["description"],
    "additionalProperties": False,
}
"""The JSON schema of the structured answer (sent as ``response_format``)."""
_SECTIONS = ("system", "user", "repair")
_OPTIONS = {"places": ("yes", "no"), "unnamed": ("yes", "no")}


@dataclass(frozen=True)
class Prompt:
    """One prompt version: its three section templates and its options.

    Attributes:
        places: send each object's distance and direction in the facts JSON.
        unnamed: send buildings without a name (by address) and the number of matched
            buildings the list leaves out (:attr:`FactSheet.unnamed_buildings`).
    """

    version: str
    system: str
    user: str
    repair: str
    places: bool = False
    unnamed: bool = False

    def messages(self, baseline: str | None, sheet: FactSheet) -> list[dict[str, str]]:
        """The first request: system rules, then the baseline and the facts as JSON."""
        values = {"baseline": (baseline or "").strip() or "(none)",
                  "facts_json": sheet.to_json(places=self.places, unnamed=self.unnamed)}
        # one pass: a robot's description that says "{facts_json}" stays its own text
        user = _PLACEHOLDER.sub(lambda m: values[m.group(1)], self.user)
        return [{"role": "system", "content": self.system}, {"role": "user", "content": user}]

    def repair_message(self, verdict: Verdict, baseline: str | None) -> dict[str, str]:
        """The follow-up naming what the last answer got wrong."""
        return {"role": "user",
                "content": self.repair.replace("{problems}", problems(verdict, baseline))}


_PLACEHOLDER = re.compile(r"\{(baseline|facts_json)\}")


def problems(verdict: Verdict, baseline: str | None) -> str:
    """The verdict as a bullet list the model can act on."""
    lines = [f"- missing, add it: {m}" for m in verdict.missing]
    lines += [f"- not in the facts or the baseline, remove it: {f}" for f in verdict.foreign]
    if verdict.dropped_baseline:
        lines.append(f"- the baseline was dropped; keep what it says: {(baseline or '').strip()}")
    return "\n".join(lines) or "- the answer was not the requested JSON object"


def read_sections(version: str, required: tuple[str, ...]) -> dict[str, str]:
    """The ``### <name>`` sections of ``prompts/<version>.txt``, each stripped.

    Lines before the first section are comments.

    Raises:
        NotFound: no such version (the message lists the shipped ones), or the
            file lacks one of ``required``.
    """
    folder = resources.files("pgg.augment").joinpath("prompts")
    path = folder.joinpath(f"{version}.txt")
    if not path.is_file():
        shipped = sorted(p.name.removesuffix(".txt") for p in folder.iterdir()
                         if p.name.endswith(".txt"))
        raise NotFound(f"prompt {version!r} not found; shipped: {', '.join(shipped)}")
    sections: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("### "):
            current = sections.setdefault(line[4:].strip(), [])
        elif current is not None:
            current.append(line)
    absent = [s for s in required if s not in sections]
    if absent:
        raise NotFound(f"prompt {version!r} lacks section(s): {', '.join(absent)}")
    return {name: "\n".join(lines).strip() for name, lines in sections.items()}


def _options(version: str, text: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            continue
        key, _, value = (part.strip() for part in line.partition(":"))
        if value not in _OPTIONS.get(key, ()):
            valid = "; ".join(f"{k}: {'|'.join(v)}" for k, v in _OPTIONS.items())
            raise NotFound(f"prompt {version!r} has an unknown option line {line.strip()!r}; "
                           f"valid: {valid}")
        out[key] = value
    return out


@cache
def load_prompt(version: str = DEFAULT_PROMPT) -> Prompt:
    """Read the rewrite prompt ``prompts/<version>.txt`` shipped with the package.

    Raises:
        NotFound: no such version, the file lacks one of the sections, or it
            has an option line that is not known.
    """
    sections = read_sections(version, _SECTIONS)
    options = _options(version, sections.get("options", ""))
    return Prompt(version=version, **{s: sections[s] for s in _SECTIONS},
                  places=options.get("places") == "yes",
                  unnamed=options.get("unnamed") == "yes")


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
