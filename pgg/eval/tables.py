"""Markdown tables of evaluation results, laid out like Table I of the paper.

Rows are object categories (Buildings, Paths); for each comparison
(OSM vs GT, OSM vs Detection, GT vs Detection) there is an F1 and a subset
accuracy column, each written ``value [lo, hi]``. Pure string formatting.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from pgg.errors import InvalidInput
from pgg.eval.metrics import Estimate

# key -> column/row label, in table order
CATEGORIES: dict[str, str] = {"buildings": "Buildings", "paths": "Paths"}
COMPARISONS: dict[str, str] = {
    "osm_vs_gt": "OSM vs GT",
    "osm_vs_detection": "OSM vs Detection",
    "gt_vs_detection": "GT vs Detection",
}
METRICS: dict[str, str] = {"f1": "F1", "subset_accuracy": "Subset acc."}

MISSING = "n/a"

Cell = Estimate | float
MetricsTable = Mapping[str, Mapping[str, Mapping[str, Cell]]]


def format_estimate(value: Cell, digits: int = 2) -> str:
    """``0.87 [0.81, 0.92]`` for an :class:`Estimate`, ``0.87`` for a bare float."""
    if isinstance(value, Estimate):
        return f"{value.value:.{digits}f} [{value.lo:.{digits}f}, {value.hi:.{digits}f}]"
    return f"{value:.{digits}f}"


def _escape(cell: str) -> str:
    return cell.replace("|", "\\|").replace("\n", " ")


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub-flavoured markdown table, columns padded to equal width.

    The first column is left-aligned (row labels), the others right-aligned.
    ``|`` inside a cell is escaped and newlines become spaces.

    Raises:
        InvalidInput: when the header is empty or a row has a different number
            of cells than the header.
    """
    if not header:
        raise InvalidInput("header", "need at least one column")
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise InvalidInput(f"rows[{i}]", f"expected {len(header)} cells like the header, "
                                             f"got {len(row)}")
    cells = [[_escape(c) for c in header], *([_escape(c) for c in r] for r in rows)]
    widths = [max(3, *(len(r[j]) for r in cells)) for j in range(len(header))]

    def line(row: Sequence[str]) -> str:
        padded = [row[0].ljust(widths[0]), *(c.rjust(w) for c, w in zip(row[1:], widths[1:],
                                                                            strict=True))]
        return "| " + " | ".join(padded) + " |"

    rule = ["-" * widths[0], *("-" * (w - 1) + ":" for w in widths[1:])]
    return "\n".join([line(cells[0]), "| " + " | ".join(rule) + " |",
                      *(line(r) for r in cells[1:])]) + "\n"


def _check_keys(given: Mapping[str, object], valid: Mapping[str, str], field: str) -> None:
    unknown = sorted(set(given) - set(valid))
    if unknown:
        raise InvalidInput(field, f"unknown key(s) {', '.join(map(repr, unknown))}; "
                                  f"valid: {', '.join(valid)}")


def grounding_table(metrics: MetricsTable, digits: int = 2) -> str:
    """Table I of the paper as markdown.

    Args:
        metrics: ``metrics[category][comparison][metric]`` with keys from
            :data:`CATEGORIES`, :data:`COMPARISONS` and :data:`METRICS`; each
            value an :class:`Estimate` (written with its CI) or a bare float.
            Missing entries are written ``n/a``; a category with no entry at
            all is left out.
        digits: decimals of every number.

    Raises:
        InvalidInput: on an unknown key (a typo would silently drop a column).
    """
    _check_keys(metrics, CATEGORIES, "metrics")
    header = [""] + [f"{c} {m}" for c in COMPARISONS.values() for m in METRICS.values()]
    rows = []
    for cat, cat_label in CATEGORIES.items():
        if cat not in metrics:
            continue
        by_cmp = metrics[cat]
        _check_keys(by_cmp, COMPARISONS, f"metrics.{cat}")
        row = [cat_label]
        for cmp in COMPARISONS:
            by_metric = by_cmp.get(cmp, {})
            _check_keys(by_metric, METRICS, f"metrics.{cat}.{cmp}")
            row += [format_estimate(by_metric[m], digits) if m in by_metric else MISSING
                    for m in METRICS]
        rows.append(row)
    return markdown_table(header, rows)
