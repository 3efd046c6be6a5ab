"""The paper's evaluation Tables I-III computed from plain records.

* Table I (grounding): per category (buildings, paths) and comparison, F1 and
  subset accuracy over windows with 95 % percentile-bootstrap CIs, and the MAE
  of per-window object counts per class.
* Table II (descriptions): prevalence of each error category over the
  descriptions with Wilson 95 % CIs. The four automatic "Not Included All ..."
  categories are computed from the texts by :func:`missing_items`; manual
  labels given with a description are added as further categories.
* Table III (raters): Cohen's kappa and raw agreement per rated category, for
  every pair of raters.

The records come from files (:mod:`pgg.eval.files`); rendering lives in
:mod:`pgg.eval.render`. Everything here is pure.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pgg.augment.template import usage_words
from pgg.errors import InvalidInput
from pgg.eval.metrics import (
    Estimate,
    cohens_kappa,
    count_mae,
    f1_with_ci,
    subset_accuracy_with_ci,
    wilson_ci,
)
from pgg.eval.tables import CATEGORIES
from pgg.schemas import Fact

ROLES = ("predicted", "truth", "detected")
"""Id sets a window may hold per category (``detected`` is optional)."""

# comparison -> (prediction role, reference role); see module docstring of pgg.eval.scenario
COMPARISON_ROLES: dict[str, tuple[str, str]] = {
    "osm_vs_gt": ("predicted", "truth"),
    "osm_vs_detection": ("predicted", "detected"),
    "gt_vs_detection": ("detected", "truth"),
}

AUTOMATIC_ERRORS: dict[str, str] = {
    "buildings": "Not Included All Buildings",
    "paths": "Not Included All Paths",
    "persons": "Not Included All Persons",
    "objects": "Not Included All Objects",
}
"""Error categories computed from the texts: key -> label of Table II."""

ANY_ERROR = "Any Error"
UNCOUNTED = frozenset({"person"})
"""Count classes not checked as objects (persons are checked by pseudonym)."""


# --- records -----------------------------------------------------------------

@dataclass(frozen=True)
class MatchRecord:
    """One window of Table I input.

    Attributes:
        window_id: the window's id.
        sets: ``sets[category][role]`` the OSM ids of the window, with category
            in :data:`pgg.eval.tables.CATEGORIES` and role in :data:`ROLES`.
        predicted_counts: unique objects per class pgg reported, or None.
        true_counts: real objects per class in view, or None.
    """

    window_id: str
    sets: Mapping[str, Mapping[str, frozenset[Hashable]]]
    predicted_counts: Mapping[str, int] | None = None
    true_counts: Mapping[str, int] | None = None


@dataclass(frozen=True)
class DescriptionRecord:
    """One description of Table II input: its text, the facts it must state,
    the object counts it must state and optional manual error labels (0/1)."""

    window_id: str
    text: str
    facts: Sequence[Fact] = ()
    counts: Mapping[str, int] = field(default_factory=dict)
    labels: Mapping[str, int] = field(default_factory=dict)


Ratings = Mapping[str, Mapping[tuple[str, str], int]]
"""rater name -> (window_id, category) -> label 0/1."""


# --- results -----------------------------------------------------------------

@dataclass(frozen=True)
class ComparisonScore:
    """F1 and subset accuracy (with CIs) of one category and comparison."""

    f1: Estimate
    subset_accuracy: Estimate
    n_windows: int


@dataclass(frozen=True)
class GroundingTable:
    """Table I. ``scores[category][comparison]``; ``count_mae[class]`` in objects."""

    n_windows: int
    scores: dict[str, dict[str, ComparisonScore]]
    count_mae: dict[str, float]


@dataclass(frozen=True)
class Prevalence:
    """``k`` of ``n`` descriptions carry an error, with its Wilson CI."""

    label: str
    k: int
    n: int
    lo: float
    hi: float

    @property
    def value(self) -> float:
        """The share k / n."""
        return self.k / self.n


@dataclass(frozen=True)
class ErrorTable:
    """Table II: one :class:`Prevalence` per category, then any error; and per
    window the items each automatic check found missing (windows with none left out)."""

    n_descriptions: int
    categories: list[Prevalence]
    any_error: Prevalence
    missing: dict[str, dict[str, list[str]]]


@dataclass(frozen=True)
class Agreement:
    """Agreement of two raters on one category over ``n_items`` windows."""

    category: str
    rater_a: str
    rater_b: str
    n_items: int
    kappa: float
    raw_agreement: float


@dataclass(frozen=True)
class AgreementTable:
    """Table III: one row per category and pair of raters."""

    raters: list[str]
    rows: list[Agreement]


@dataclass(frozen=True)
class EvalReport:
    """Whichever of Tables I-III had input, and the bootstrap settings used."""

    grounding: GroundingTable | None
    errors: ErrorTable | None
    agreement: AgreementTable | None
    seed: int
    n_resamples: int


# --- Table I -----------------------------------------------------------------

def grounding_table(records: Sequence[MatchRecord], *, seed: int = 0,
                    n_resamples: int = 2000) -> GroundingTable:
    """Table I from per-window id sets and counts.

    A category enters the table when its windows hold it; each comparison of
    :data:`COMPARISON_ROLES` whose two roles every window holds gets a cell.
    Count classes missing from a window's counts count as 0 there.

    Args:
        records: one per window.
        seed: bootstrap seed (same seed, same intervals).
        n_resamples: bootstrap resamples; more is steadier and linearly slower.

    Raises:
        InvalidInput: no windows, or a category/role/count held by some windows only.
    """
    if not records:
        raise InvalidInput("matches", "need at least one window")
    scores: dict[str, dict[str, ComparisonScore]] = {}
    for cat in CATEGORIES:
        held = [cat in r.sets for r in records]
        if not any(held):
            continue
        _all_or_none(records, held, cat)
        by_cmp: dict[str, ComparisonScore] = {}
        for cmp, (pred_role, ref_role) in COMPARISON_ROLES.items():
            roles = [pred_role in r.sets[cat] and ref_role in r.sets[cat] for r in records]
            if not any(roles):
                continue
            _all_or_none(records, roles, f"{cat}.{pred_role}/{ref_role}")
            preds = [r.sets[cat][pred_role] for r in records]
            refs = [r.sets[cat][ref_role] for r in records]
            by_cmp[cmp] = ComparisonScore(
                f1=f1_with_ci(preds, refs, n_resamples=n_resamples, seed=seed),
                subset_accuracy=subset_accuracy_with_ci(preds, refs, n_resamples=n_resamples,
                                                        seed=seed),
                n_windows=len(records))
        scores[cat] = by_cmp
    with_counts = [r.predicted_counts is not None and r.true_counts is not None
                   for r in records]
    mae: dict[str, float] = {}
    if any(with_counts):
        _all_or_none(records, with_counts, "counts")
        classes = sorted({c for r in records for c in (*(r.predicted_counts or {}),
                                                       *(r.true_counts or {}))})
        for c in classes:
            mae[c] = count_mae([(r.predicted_counts or {}).get(c, 0) for r in records],
                               [(r.true_counts or {}).get(c, 0) for r in records])
    if not scores and not mae:
        raise InvalidInput("matches", f"no window holds any of {', '.join(CATEGORIES)} "
                                      "or counts")
    return GroundingTable(len(records), scores, mae)


def _all_or_none(records: Sequence[MatchRecord], held: Sequence[bool], what: str) -> None:
    if not all(held):
        first = next(r.window_id for r, h in zip(records, held, strict=True) if not h)
        raise InvalidInput(f"window {first!r}", f"lacks {what}, which other windows have; "
                                                "give it in every window or in none")


# --- Table II ----------------------------------------------------------------

_ONES = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
         "eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen", "seventeen",
         "eighteen", "nineteen")
_TENS = ("twenty", "thirty", "forty", "fifty", "sixty", "seventy", "eighty", "ninety")


def _phrase_pattern(phrase: str) -> str:
    words = phrase.replace("_", " ").split()
    return r"(?<!\w)" + r"[\s_]+".join(re.escape(w) for w in words) + r"(?!\w)"


def mentions(text: str, phrase: str) -> bool:
    """Whether ``phrase`` occurs in ``text`` as whole words, ignoring case;
    underscores and runs of spaces match each other (``living_street`` is
    found as "living street")."""
    if not phrase.strip():
        return False
    return re.search(_phrase_pattern(phrase), text, re.IGNORECASE) is not None


def mentions_count(text: str, n: int) -> bool:
    """Whether the count ``n`` occurs in ``text`` as digits ("3", not part of
    "13" or "3.5") or, for n < 100, as an English number word ("three",
    "twenty-one" / "twenty one")."""
    digits = rf"(?<![\w.,]){n}(?![\w]|[.,]\d)"
    if re.search(digits, text):
        return True
    if not 0 <= n < 100:
        return False
    if n < 20:
        word = _ONES[n]
    else:
        tens, ones = divmod(n, 10)
        word = _TENS[tens - 2] + (rf"[\s-]+{_ONES[ones]}" if ones else "")
    return re.search(rf"(?<!\w){word}(?!\w)", text, re.IGNORECASE) is not None


def missing_items(text: str, facts: Sequence[Fact],
                  counts: Mapping[str, int]) -> dict[str, list[str]]:
    """The facts a description leaves out, per automatic error category.

    * buildings: a building fact with a name is included if its name appears;
    * paths: a path fact is included if its usage appears (the OSM value, or the
      phrase the template writes for it, :func:`pgg.augment.template.usage_words`:
      "minor road" for ``unclassified``), and its surface too when it has one (a
      path with neither is not checked);
    * persons: a person fact is included if its pseudonym (``track_id``) appears;
    * objects: each count > 0 (persons excepted) is included if the number
      appears as digits or a number word (see :func:`mentions_count`).

    Returns:
        ``{category: [missing item, ...]}`` for every key of
        :data:`AUTOMATIC_ERRORS`, each list sorted and without duplicates.
    """
    missing: dict[str, set[str]] = {k: set() for k in AUTOMATIC_ERRORS}
    for f in facts:
        if f.kind == "building" and f.name and not mentions(text, f.name):
            missing["buildings"].add(f.name)
        elif f.kind == "path" and (f.usage or f.surface):
            parts = [p for p in (f.usage, f.surface) if p]
            said = (not f.usage or mentions(text, f.usage)
                    or mentions(text, usage_words(f.usage))) and (
                not f.surface or mentions(text, f.surface))
            if not said:
                missing["paths"].add(" ".join(reversed(parts)))
        elif f.kind == "person" and not mentions(text, f.track_id):
            missing["persons"].add(f.track_id)
    for cls, n in counts.items():
        if cls not in UNCOUNTED and n > 0 and not mentions_count(text, n):
            missing["objects"].add(f"{n} {cls}")
    return {k: sorted(v) for k, v in missing.items()}


def error_table(records: Sequence[DescriptionRecord],
                confidence: float = 0.95) -> ErrorTable:
    """Table II: the share of descriptions with each error, with Wilson CIs.

    The denominator of every category is all descriptions (one without a
    building fact cannot miss a building, and counts as correct there). Manual
    labels enter as their own categories (a description without a label of a
    category that others have counts as 0 there); "Any Error" is a description
    with at least one automatic or manual error.

    Raises:
        InvalidInput: no descriptions, or a manual category named like an
            automatic one.
    """
    if not records:
        raise InvalidInput("descriptions", "need at least one description")
    manual = sorted({c for r in records for c in r.labels})
    clash = set(manual) & {*AUTOMATIC_ERRORS.values(), ANY_ERROR}
    if clash:
        raise InvalidInput("labels", f"{sorted(clash)[0]!r} is computed from the texts; "
                                     "give manual labels other names")
    n = len(records)
    flags = np.zeros((n, len(AUTOMATIC_ERRORS) + len(manual)), dtype=bool)
    missing: dict[str, dict[str, list[str]]] = {}
    for i, r in enumerate(records):
        found = missing_items(r.text, r.facts, r.counts)
        flags[i, :len(AUTOMATIC_ERRORS)] = [bool(found[k]) for k in AUTOMATIC_ERRORS]
        flags[i, len(AUTOMATIC_ERRORS):] = [bool(r.labels.get(c, 0)) for c in manual]
        if any(found.values()):
            missing[r.window_id] = {k: v for k, v in found.items() if v}

    def prevalence(label: str, hits: npt.NDArray[np.bool_]) -> Prevalence:
        k = int(hits.sum())
        lo, hi = wilson_ci(k, n, confidence)
        return Prevalence(label, k, n, lo, hi)

    labels = [*AUTOMATIC_ERRORS.values(), *manual]
    cats = [prevalence(label, flags[:, j]) for j, label in enumerate(labels)]
    return ErrorTable(n, cats, prevalence(ANY_ERROR, np.asarray(flags.any(axis=1))), missing)


# --- Table III ---------------------------------------------------------------

def agreement_table(ratings: Ratings) -> AgreementTable:
    """Table III: Cohen's kappa and raw agreement per category and rater pair.

    Every rater must have rated the same (window, category) items; kappa is
    1.0 where both raters gave one single label throughout (see
    :func:`pgg.eval.metrics.cohens_kappa`).

    Raises:
        InvalidInput: fewer than two raters, or raters who rated different items.
    """
    raters = list(ratings)
    if len(raters) < 2:
        raise InvalidInput("ratings", f"need two or more raters, got {len(raters)}")
    items = set(ratings[raters[0]])
    if not items:
        raise InvalidInput(f"ratings.{raters[0]}", "rated no items")
    for other in raters[1:]:
        theirs = set(ratings[other])
        if theirs != items:
            gap = sorted(items ^ theirs)[0]
            who = raters[0] if gap in items else other
            raise InvalidInput(f"ratings.{other}",
                               f"rated other items than {raters[0]}: only {who} rated "
                               f"window {gap[0]!r} category {gap[1]!r}")
    rows: list[Agreement] = []
    for cat in sorted({c for _, c in items}):
        keys = sorted(k for k in items if k[1] == cat)
        for a, b in itertools.combinations(raters, 2):
            la = [ratings[a][k] for k in keys]
            lb = [ratings[b][k] for k in keys]
            raw = float(np.mean(np.asarray(la) == np.asarray(lb)))
            rows.append(Agreement(cat, a, b, len(keys), cohens_kappa(la, lb), raw))
    return AgreementTable(raters, rows)
