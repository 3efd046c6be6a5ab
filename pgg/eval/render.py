"""Write an :class:`~pgg.eval.report.EvalReport` as markdown, LaTeX or JSON.

Markdown and LaTeX share one layout (:func:`report_tables`): a title and a
grid of cells per table, numbers with ``digits`` decimals and intervals as
``value [lo, hi]``. JSON carries the full-precision numbers.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from pgg.errors import InvalidInput
from pgg.eval.metrics import Estimate
from pgg.eval.report import (
    AgreementTable,
    ErrorTable,
    EvalReport,
    GroundingTable,
    Prevalence,
)
from pgg.eval.tables import CATEGORIES, COMPARISONS, METRICS, MISSING, format_estimate
from pgg.eval.tables import markdown_table as _markdown_grid


@dataclass(frozen=True)
class Grid:
    """One table laid out as strings: a title, a header row and body rows."""

    title: str
    header: list[str]
    rows: list[list[str]]


def _grounding_grids(t: GroundingTable, digits: int) -> list[Grid]:
    grids = []
    if t.scores:
        cmps = [c for c in COMPARISONS if any(c in s for s in t.scores.values())]
        header = ["", *(f"{COMPARISONS[c]} {m}" for c in cmps for m in METRICS.values())]
        rows = []
        for cat, by_cmp in t.scores.items():
            row = [CATEGORIES[cat]]
            for c in cmps:
                score = by_cmp.get(c)
                row += ([format_estimate(score.f1, digits),
                         format_estimate(score.subset_accuracy, digits)] if score
                        else [MISSING, MISSING])
            rows.append(row)
        grids.append(Grid(f"Table I: grounding ({t.n_windows} windows, 95 % bootstrap CIs)",
                          header, rows))
    if t.count_mae:
        grids.append(Grid(f"Table I: object counts ({t.n_windows} windows)",
                          ["Class", "Count MAE"],
                          [[c, f"{v:.{digits}f}"] for c, v in t.count_mae.items()]))
    return grids


def _prevalence_row(p: Prevalence, digits: int) -> list[str]:
    return [p.label, f"{p.value:.{digits}f} [{p.lo:.{digits}f}, {p.hi:.{digits}f}]",
            f"{p.k}/{p.n}"]


def _error_grid(t: ErrorTable, digits: int) -> Grid:
    rows = [_prevalence_row(p, digits) for p in (*t.categories, t.any_error)]
    return Grid(f"Table II: description errors ({t.n_descriptions} descriptions, "
                "Wilson 95 % CIs)", ["Error", "Share", "k/n"], rows)


def _agreement_grid(t: AgreementTable, digits: int) -> Grid:
    rows = [[a.category, f"{a.rater_a} vs {a.rater_b}", str(a.n_items),
             f"{a.kappa:.{digits}f}", f"{a.raw_agreement:.{digits}f}"] for a in t.rows]
    return Grid(f"Table III: rater agreement ({len(t.raters)} raters)",
                ["Category", "Raters", "n", "Cohen's kappa", "Raw agreement"], rows)


def report_tables(report: EvalReport, digits: int = 2) -> list[Grid]:
    """The tables of ``report`` in order (I, II, III), those without input left out."""
    grids: list[Grid] = []
    if report.grounding is not None:
        grids += _grounding_grids(report.grounding, digits)
    if report.errors is not None:
        grids.append(_error_grid(report.errors, digits))
    if report.agreement is not None:
        grids.append(_agreement_grid(report.agreement, digits))
    return grids


def to_markdown(report: EvalReport, digits: int = 2) -> str:
    """Each table as ``### title`` and a GitHub-flavoured markdown table."""
    return "\n".join(f"### {g.title}\n\n{_markdown_grid(g.header, g.rows)}"
                     for g in report_tables(report, digits))


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                  "^": r"\textasciicircum{}"}
_LATEX_RE = re.compile("|".join(re.escape(c) for c in _LATEX_SPECIAL))


def latex_escape(text: str) -> str:
    """``text`` with LaTeX's special characters escaped (``_`` -> ``\\_``)."""
    return _LATEX_RE.sub(lambda m: _LATEX_SPECIAL[m.group(0)], text)


def latex_tabular(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A ``tabular`` with ``\\hline`` rules, first column left-aligned, the rest right."""
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise InvalidInput(f"rows[{i}]", f"expected {len(header)} cells like the header, "
                                             f"got {len(row)}")

    def line(cells: Sequence[str]) -> str:
        return " & ".join(latex_escape(c) for c in cells) + r" \\"

    spec = "l" + "r" * (len(header) - 1)
    return "\n".join([rf"\begin{{tabular}}{{{spec}}}", r"\hline", line(header), r"\hline",
                      *(line(r) for r in rows), r"\hline", r"\end{tabular}"]) + "\n"


def to_latex(report: EvalReport, digits: int = 2) -> str:
    """Each table as a ``% title`` comment and a ``tabular``."""
    return "\n".join(f"% {g.title}\n{latex_tabular(g.header, g.rows)}"
                     for g in report_tables(report, digits))


def _estimate(e: Estimate) -> dict[str, float]:
    return {"value": e.value, "lo": e.lo, "hi": e.hi}


def _prevalence(p: Prevalence) -> dict[str, Any]:
    return {"category": p.label, "k": p.k, "n": p.n, "value": p.value, "lo": p.lo, "hi": p.hi}


def report_dict(report: EvalReport) -> dict[str, Any]:
    """The report as plain JSON-ready data (tables without input are null)."""
    out: dict[str, Any] = {"seed": report.seed, "n_resamples": report.n_resamples,
                           "table_i": None, "table_ii": None, "table_iii": None}
    if (g := report.grounding) is not None:
        out["table_i"] = {
            "n_windows": g.n_windows,
            "scores": {cat: {cmp: {"f1": _estimate(s.f1),
                                   "subset_accuracy": _estimate(s.subset_accuracy),
                                   "n_windows": s.n_windows}
                             for cmp, s in by_cmp.items()}
                       for cat, by_cmp in g.scores.items()},
            "count_mae": dict(g.count_mae)}
    if (e := report.errors) is not None:
        out["table_ii"] = {"n_descriptions": e.n_descriptions,
                           "categories": [_prevalence(p) for p in e.categories],
                           "any_error": _prevalence(e.any_error),
                           "missing": e.missing}
    if (a := report.agreement) is not None:
        out["table_iii"] = {"raters": a.raters, "rows": [
            {"category": r.category, "raters": [r.rater_a, r.rater_b], "n_items": r.n_items,
             "kappa": r.kappa, "raw_agreement": r.raw_agreement} for r in a.rows]}
    return out


def to_json(report: EvalReport, digits: int = 2) -> str:
    """The report as indented JSON (``digits`` is ignored: full precision)."""
    del digits
    return json.dumps(report_dict(report), indent=2, ensure_ascii=False, allow_nan=False) + "\n"


FORMATS: dict[str, Callable[[EvalReport, int], str]] = {
    "markdown": to_markdown, "latex": to_latex, "json": to_json}
"""Output format name -> renderer."""


def render(report: EvalReport, fmt: str = "markdown", digits: int = 2) -> str:
    """``report`` in format ``fmt`` (a key of :data:`FORMATS`).

    Raises:
        InvalidInput: an unknown format, naming the valid ones; ``digits`` outside
            [0, 15] (a float has about 15 significant decimals).
    """
    if fmt not in FORMATS:
        raise InvalidInput("format", f"unknown format {fmt!r}; valid: {', '.join(FORMATS)}")
    if isinstance(digits, bool) or not isinstance(digits, int) or not 0 <= digits <= 15:
        raise InvalidInput("digits", f"must be an integer in [0, 15], got {digits!r}")
    return FORMATS[fmt](report, digits)
