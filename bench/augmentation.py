"""Augmentation benchmark: automatic error categories of three description paths.

Simulates a recording on the bundled map (:mod:`pgg.sim`), grounds every window
with the default model and, per window, produces a description three ways:

* ``template``: :func:`pgg.augment.template.complete_description` (the fallback);
* ``unchecked_llm``: the first answer of a scripted "LLM", taken as is;
* ``checked_llm``: :func:`pgg.augment.rewrite.augment` against the same server
  (check, re-prompt with what is wrong, else the template).

The scripted LLM is an OpenAI-compatible chat server on loopback (FastAPI under
uvicorn, in a thread). Its answer is a correct rewrite built deterministically
from the window's facts (:func:`correct_text`: the baseline kept, then every
confident fact), corrupted per call with the paper's error rates, drawn
independently per category: omit a building name (9 %), a person (7 %), a path
(5 %), invent a foreign building name (13 %, a map building that is not in the
window). An error can only be injected where the window allows it (a window
without buildings cannot miss one), so each rate is divided by the share of
windows that allow it: the expected prevalence over all windows is then the
paper's. The server keeps injecting on every call, repairs included, so a repair
may fail too and end in the template.

For each path, Table II's automatic categories (:func:`pgg.eval.report.error_table`:
Not Included All Buildings / Paths / Persons / Objects) plus "Foreign Entities"
(:func:`pgg.augment.validate.check`'s ``foreign``) and "Baseline Dropped", with
Wilson 95 % CIs, and "Any Error"; for the checked path the count and share of
each result path (llm / llm_repaired / template) and the repairs. The prompt is
the default version (``prompt`` in the output); ``facts_with_place`` counts the
stated facts that carry a distance (which that prompt's JSON then shows).
Prints JSON, then markdown.

Usage: ``python bench/augmentation.py [--quick] [--json] [--minutes M] [--seed S]``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import uvicorn
from fastapi import FastAPI, Request, Response

from pgg.augment.facts import FactSheet, PathFact, fact_sheet
from pgg.augment.llm import ChatClient, LlmSettings
from pgg.augment.prompt import ANSWER_SCHEMA, DEFAULT_PROMPT, load_prompt, parse_answer
from pgg.augment.rewrite import AugmentSettings, augment
from pgg.augment.template import MIN_PROBABILITY, complete_description, unnamed_phrase
from pgg.augment.validate import check
from pgg.eval.metrics import wilson_ci
from pgg.eval.report import DescriptionRecord, ErrorTable, Prevalence, error_table, missing_items
from pgg.eval.tables import markdown_table
from pgg.grounding.window import GroundingConfig, RecordingState, ground_window
from pgg.osm import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import Fact
from pgg.sim import ScenarioConfig, simulate

ERROR_RATES: dict[str, float] = {"omit_building": 0.09, "omit_person": 0.07,
                                 "omit_path": 0.05, "foreign_entity": 0.13}
"""The paper's error prevalences (Llama4, Table II), injected by the scripted LLM."""
INJECTED_CATEGORY = {"omit_building": "Not Included All Buildings",
                     "omit_person": "Not Included All Persons",
                     "omit_path": "Not Included All Paths",
                     "foreign_entity": "Foreign Entities"}
FOREIGN = "Foreign Entities"
DROPPED = "Baseline Dropped"
METHODS = ("template", "unchecked_llm", "checked_llm")
RESULT_PATHS = ("llm", "llm_repaired", "template")


# --- the windows ---------------------------------------------------------------

@dataclass
class Case:
    """One grounded window and what the scripted LLM may do with it.

    Attributes:
        stated: the confident facts a description must state (the cuts of
            :func:`pgg.augment.facts.fact_sheet`), scored by ``missing_items``.
        eligible: per error kind, the choices whose injection the checks can see
            (an omitted path whose usage and surface another path or the
            baseline still names is no omission).
    """

    window_id: str
    baseline: str
    facts: list[Fact]
    counts: dict[str, int]
    sheet: FactSheet
    stated: list[Fact]
    eligible: dict[str, list[Any]] = field(default_factory=dict)
    correct: str = ""


def stated_facts(facts: Sequence[Fact]) -> list[Fact]:
    """The facts the template and the check require: confident buildings with an
    OSM id and a name, confident paths with an OSM id, and confident persons."""
    sure = [f for f in facts if f.probability is None or f.probability >= MIN_PROBABILITY]
    return [f for f in sure if (f.kind == "building" and f.osm_id and f.name)
            or (f.kind == "path" and f.osm_id) or f.kind == "person"]


def _article(phrase: str) -> str:
    return f"{'an' if phrase[:1].lower() in 'aeiou' else 'a'} {phrase}"


def _path_phrase(p: PathFact) -> str:
    return " ".join(w for w in (p.surface, p.usage) if w) + (f" ({p.name})" if p.name else "")


def correct_text(baseline: str, sheet: FactSheet, *, drop_building: str | None = None,
                 drop_person: str | None = None, drop_path: int | None = None,
                 foreign: str | None = None) -> str:
    """A correct rewrite of the window (the baseline, then every fact), optionally
    with one building, person or path left out and a foreign name put in."""
    persons = [p for p in sheet.persons if p.pseudonym != drop_person]
    paths = [p for i, p in enumerate(sheet.paths) if i != drop_path]
    buildings = [b for b in sheet.buildings if b != drop_building]
    who = [p.pseudonym + ("" if p.speed_kmh is None else f" ({round(p.speed_kmh)} km/h)")
           for p in persons]
    if who:
        joined = who[0] if len(who) == 1 else ", ".join(who[:-1]) + " and " + who[-1]
        sentence = f"{joined} {'walks' if len(who) == 1 else 'walk'}"
    else:
        sentence = "The robot moves"
    if paths:
        sentence += f" along {_article(_path_phrase(paths[0]))}"
    near = list(buildings)
    if sheet.unnamed_buildings:  # the matched buildings the list leaves out, as a count
        near.append(unnamed_phrase(sheet.unnamed_buildings, other=bool(buildings)))
    if near:
        sentence += " near " + ", ".join(near)
    if foreign:
        sentence += f", next to {foreign}"
    sentence += "."
    if len(paths) > 1:
        sentence += " Also nearby: " + ", ".join(_article(_path_phrase(p))
                                                 for p in paths[1:]) + "."
    if sheet.counts:
        sentence += " In view: " + ", ".join(
            f"{v} {k.replace('_', ' ')}{'s' if v != 1 else ''}"
            for k, v in sorted(sheet.counts.items())) + "."
    base = baseline.strip()
    return f"{base}{'' if not base or base[-1] in '.!?' else '.'} {sentence}".strip()


def _eligible(case: Case, names: Sequence[str]) -> dict[str, list[Any]]:
    """Per error kind, the choices whose injection the automatic checks detect."""

    def missed(category: str, **drop: Any) -> bool:
        text = correct_text(case.baseline, case.sheet, **drop)
        return bool(missing_items(text, case.stated, case.counts)[category])

    known = {*case.sheet.buildings, *(p.name for p in case.sheet.paths if p.name)}
    return {
        "omit_building": [b for b in case.sheet.buildings
                          if missed("buildings", drop_building=b)],
        "omit_person": [p.pseudonym for p in case.sheet.persons
                        if missed("persons", drop_person=p.pseudonym)],
        "omit_path": [i for i in range(len(case.sheet.paths)) if missed("paths", drop_path=i)],
        "foreign_entity": [n for n in names if n not in known and check(
            correct_text(case.baseline, case.sheet, foreign=n), case.sheet,
            baseline=case.baseline).foreign],
    }


def ground_cases(osm_map: OsmMap, seed: int, minutes: float) -> list[Case]:
    """Simulate, ground every window in order (state carried) and build its case."""
    rec = simulate(osm_map, ScenarioConfig(), seed=seed, minutes=minutes)
    state = RecordingState()
    config = GroundingConfig()
    names = sorted({n for n in osm_map.buildings.names if n})
    cases = []
    for window in rec.windows:
        result, state = ground_window(osm_map, window, state, config)
        baseline = window.description or ""
        case = Case(window.window_id, baseline, result.facts, dict(result.counts),
                    fact_sheet(result.facts, result.counts), stated_facts(result.facts))
        case.correct = correct_text(baseline, case.sheet)
        case.eligible = _eligible(case, names)
        cases.append(case)
    return cases


# --- the scripted LLM ----------------------------------------------------------

def injection_probabilities(cases: Sequence[Case]) -> dict[str, float]:
    """Per error kind, the probability for a window that allows it, so that the
    expected prevalence over all windows is :data:`ERROR_RATES`."""
    out = {}
    for kind, rate in ERROR_RATES.items():
        n_ok = sum(bool(c.eligible[kind]) for c in cases)
        out[kind] = min(1.0, rate * len(cases) / n_ok) if n_ok else 0.0
    return out


def scripted_answer(case: Case, attempt: int, seed: int,
                    probability: dict[str, float]) -> tuple[str, list[str]]:
    """The scripted model's description for ``case`` at its ``attempt``-th call
    (0 = the first request, n = after n repair prompts) and the errors injected.

    Every category draws from its own stream seeded by (seed, window, attempt,
    kind): the same call always gives the same answer, in any order.
    """
    drop: dict[str, Any] = {}
    injected = []
    arg = {"omit_building": "drop_building", "omit_person": "drop_person",
           "omit_path": "drop_path", "foreign_entity": "foreign"}
    for kind in ERROR_RATES:
        rng = random.Random(f"{seed}/{case.window_id}/{attempt}/{kind}")
        if rng.random() < probability[kind] and case.eligible[kind]:
            drop[arg[kind]] = rng.choice(case.eligible[kind])
            injected.append(kind)
    return correct_text(case.baseline, case.sheet, **drop), injected


class ScriptedLlm:
    """An OpenAI-compatible chat server whose answers carry injected errors.

    The request's ``model`` names the window; the number of assistant messages
    in the conversation is the attempt (each repair adds one).
    """

    def __init__(self, cases: Sequence[Case], seed: int, probability: dict[str, float]) -> None:
        self.cases = {c.window_id: c for c in cases}
        self.seed = seed
        self.probability = probability
        self.calls = 0
        self.injected: Counter[str] = Counter()
        self._lock = threading.Lock()

    def app(self) -> FastAPI:
        app = FastAPI()

        async def chat(request: Request) -> Response:
            body = await request.json()
            case = self.cases.get(str(body.get("model")))
            if case is None:
                return Response(json.dumps({"error": "unknown model"}), status_code=404,
                                media_type="application/json")
            attempt = sum(m.get("role") == "assistant" for m in body.get("messages", []))
            text, injected = scripted_answer(case, attempt, self.seed, self.probability)
            with self._lock:
                self.calls += 1
                self.injected.update(injected)
            content = json.dumps({"description": text}, ensure_ascii=False)
            return Response(json.dumps({
                "id": f"chatcmpl-{self.calls}", "object": "chat.completion",
                "model": case.window_id,
                "choices": [{"index": 0, "finish_reason": "stop",
                             "message": {"role": "assistant", "content": content}}]}),
                media_type="application/json")

        app.add_api_route("/v1/chat/completions", chat, methods=["POST"])
        return app


class Served:
    """``app`` under uvicorn on a free loopback port, in a daemon thread."""

    def __init__(self, app: FastAPI) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            self.port = int(s.getsockname()[1])
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="error",
                                lifespan="off", ws="none", timeout_graceful_shutdown=1)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> str:
        self.thread.start()
        deadline = time.monotonic() + 10.0
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("scripted LLM server did not start")
            time.sleep(0.01)
        return f"http://127.0.0.1:{self.port}"

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5.0)


# --- the three paths -----------------------------------------------------------

@dataclass
class Outcome:
    """One window's text per method and the checked path's bookkeeping."""

    texts: dict[str, str]
    path: str
    repairs: int
    reason: str | None
    first_injected: list[str]


async def describe_all(cases: Sequence[Case], base_url: str, seed: int,
                       probability: dict[str, float]) -> list[Outcome]:
    """Template, first LLM answer and checked rewrite for every window."""
    out = []
    settings = AugmentSettings()
    prompt = load_prompt(settings.prompt_version)
    for case in cases:
        template = complete_description(case.baseline, case.facts, case.counts)
        llm = LlmSettings(base_url=base_url, model=case.window_id, read_timeout_s=10.0)
        async with ChatClient(llm) as client:
            first = await client.complete(prompt.messages(case.baseline, case.sheet),
                                          json_schema=ANSWER_SCHEMA)
            unchecked = parse_answer(first) or ""
            checked = await augment(case.baseline, case.facts, case.counts, client, settings)
        _, injected = scripted_answer(case, 0, seed, probability)
        out.append(Outcome({"template": template, "unchecked_llm": unchecked,
                            "checked_llm": checked.text}, checked.path, checked.repairs,
                           checked.reason, injected))
    return out


# --- scoring -------------------------------------------------------------------

def _prevalence(p: Prevalence) -> dict[str, Any]:
    return {"k": p.k, "n": p.n, "value": round(p.value, 4), "ci": [round(p.lo, 4), round(p.hi, 4)]}


def _share(k: int, n: int) -> dict[str, Any]:
    lo, hi = wilson_ci(k, n)
    return {"k": k, "n": n, "value": round(k / n, 4), "ci": [round(lo, 4), round(hi, 4)]}


def score(cases: Sequence[Case], texts: Sequence[str]) -> tuple[ErrorTable, int]:
    """Table II over the windows' texts (foreign entities and a dropped baseline
    enter as labels from :func:`check`) and how many texts pass the whole check."""
    records, passed = [], 0
    for case, text in zip(cases, texts, strict=True):
        verdict = check(text, case.sheet, baseline=case.baseline)
        passed += verdict.ok
        records.append(DescriptionRecord(
            case.window_id, text, case.stated, case.counts,
            labels={FOREIGN: int(bool(verdict.foreign)), DROPPED: int(verdict.dropped_baseline)}))
    return error_table(records), passed


def run(seed: int, minutes: float) -> dict[str, Any]:
    """The benchmark as a JSON-able dict."""
    t0 = time.perf_counter()
    osm_map = load_map(BUNDLED_MAP)
    cases = ground_cases(osm_map, seed, minutes)
    t_ground = time.perf_counter() - t0
    n = len(cases)
    probability = injection_probabilities(cases)
    server = ScriptedLlm(cases, seed, probability)
    with Served(server.app()) as base_url:
        outcomes = asyncio.run(describe_all(cases, base_url, seed, probability))
    methods: dict[str, Any] = {}
    for m in METHODS:
        table, passed = score(cases, [o.texts[m] for o in outcomes])
        methods[m] = {"categories": {p.label: _prevalence(p) for p in table.categories},
                      "any_error": _prevalence(table.any_error), "passes_check": passed,
                      "missing_examples": dict(list(table.missing.items())[:3])}
    first = Counter(k for o in outcomes for k in o.first_injected)
    injection = {kind: {"paper_rate": rate,
                        "windows_allowing": sum(bool(c.eligible[kind]) for c in cases),
                        "p_if_allowed": round(probability[kind], 4),
                        "first_answers": _share(first[kind], n),
                        "all_calls": server.injected[kind]}
                 for kind, rate in ERROR_RATES.items()}
    paths = Counter(o.path for o in outcomes)
    zero = {m: all(c["k"] == 0 for c in methods[m]["categories"].values())
            for m in ("template", "checked_llm")}
    return {
        "map": Path(BUNDLED_MAP).name, "seed": seed, "minutes": minutes, "n_windows": n,
        "model": "default", "prompt": DEFAULT_PROMPT,
        "facts_with_place": _share(sum(f.distance_m is not None for c in cases for f in c.stated),
                                   max(1, sum(len(c.stated) for c in cases))),
        "correct_text_passes_check": sum(
            check(c.correct, c.sheet, baseline=c.baseline).ok for c in cases),
        "injection": injection,
        "any_error_injected_first_answers": _share(sum(bool(o.first_injected)
                                                       for o in outcomes), n),
        "methods": methods,
        "checked_llm": {
            "path_counts": {p: paths[p] for p in RESULT_PATHS},
            "paths": {p: _share(paths[p], n) for p in RESULT_PATHS},
            "repairs": {str(r): c for r, c in sorted(Counter(o.repairs for o in outcomes).items())},
            "mean_repairs": round(sum(o.repairs for o in outcomes) / n, 3),
            "llm_calls": server.calls - n,
            "fallback_reasons": dict(Counter(o.reason for o in outcomes if o.path == "template")),
        },
        "all_zero": zero,
        "elapsed_s": {"simulate_and_ground": round(t_ground, 1),
                      "total": round(time.perf_counter() - t0, 1)},
    }


def _cell(c: dict[str, Any]) -> str:
    return f"{c['value']:.2f} [{c['ci'][0]:.2f}, {c['ci'][1]:.2f}] ({c['k']}/{c['n']})"


def report(res: dict[str, Any]) -> str:
    """Markdown: the error table per method, the injection and the checked paths."""
    labels = list(res["methods"]["template"]["categories"])
    injected = {INJECTED_CATEGORY[k]: v for k, v in res["injection"].items()}
    rows = [[label] + [_cell(res["methods"][m]["categories"][label]) for m in METHODS]
            + [_cell(injected[label]["first_answers"]) if label in injected else "-"]
            for label in labels]
    rows.append(["Any Error"] + [_cell(res["methods"][m]["any_error"]) for m in METHODS]
                + [_cell(res["any_error_injected_first_answers"])])
    rows.append(["passes check"] + [f"{res['methods'][m]['passes_check']}/{res['n_windows']}"
                                    for m in METHODS] + ["-"])
    parts = [f"\n### automatic error categories, {res['n_windows']} windows "
             f"({res['map']}, seed {res['seed']}, {res['minutes']:g} min, model=default), "
             "share [Wilson 95 % CI] (k/n)\n",
             markdown_table(["category", "template", "unchecked LLM", "checked LLM",
                             "injected (first answers)"], rows)]
    inj = [[k, f"{v['paper_rate']:.2f}", f"{v['windows_allowing']}/{res['n_windows']}",
            f"{v['p_if_allowed']:.3f}", _cell(v["first_answers"]), str(v["all_calls"])]
           for k, v in res["injection"].items()]
    parts += ["\n### injected errors\n", markdown_table(
        ["error", "paper rate", "windows allowing it", "p if allowed", "first answers",
         "in all calls"], inj)]
    chk = res["checked_llm"]
    prow = [[p, str(chk["path_counts"][p]), _cell(chk["paths"][p])] for p in RESULT_PATHS]
    parts += [f"\n### checked LLM: result paths (prompt {res['prompt']}, stated facts with a "
              f"place: {_cell(res['facts_with_place'])})\n",
              markdown_table(["path", "windows", "share"], prow),
              f"\nrepairs per window {chk['repairs']} (mean {chk['mean_repairs']}), "
              f"{chk['llm_calls']} LLM calls by the checked path; fallbacks: "
              f"{chk['fallback_reasons'] or 'none'}",
              f"\nall categories 0.00: template {'PASS' if res['all_zero']['template'] else 'FAIL'}"
              f", checked LLM {'PASS' if res['all_zero']['checked_llm'] else 'FAIL'}; "
              f"elapsed {res['elapsed_s']['total']} s"]
    return "\n".join(parts)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """Command-line options."""
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--minutes", type=float, default=None,
                   help="recording length in minutes (default 6, --quick 0.5)")
    p.add_argument("--seed", type=int, default=1, help="simulation and injection seed")
    p.add_argument("--quick", action="store_true", help="half a minute of recording")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    args = p.parse_args(argv)
    if args.minutes is None:
        args.minutes = 0.5 if args.quick else 6.0
    return args


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its results."""
    args = parse_args(argv)
    res = run(args.seed, args.minutes)
    print(json.dumps(res, indent=2, ensure_ascii=False))
    if not args.json:
        print(report(res))
    return 0 if all(res["all_zero"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
