"""Markdown formatting of Table I style results."""

from __future__ import annotations

import re
from typing import Any

import pytest

from pgg.errors import InvalidInput
from pgg.eval import Estimate, format_estimate, grounding_table, markdown_table


@pytest.mark.parametrize(("value", "digits", "expected"), [
    (Estimate(0.8712, 0.8149, 0.9201), 2, "0.87 [0.81, 0.92]"),
    (Estimate(0.8712, 0.8149, 0.9201), 3, "0.871 [0.815, 0.920]"),
    (Estimate(1.0, 1.0, 1.0), 2, "1.00 [1.00, 1.00]"),
    (0.5, 2, "0.50"),
    (0.125, 1, "0.1"),
])
def test_format_estimate(value: Any, digits: int, expected: str) -> None:
    assert format_estimate(value, digits) == expected


def test_markdown_table_hand_written() -> None:
    got = markdown_table(["", "F1"], [["Buildings", "0.87"], ["Paths", "0.5"]])
    assert got == (
        "|           |   F1 |\n"
        "| --------- | ---: |\n"
        "| Buildings | 0.87 |\n"
        "| Paths     |  0.5 |\n"
    )


def test_markdown_table_escapes_pipes_and_newlines() -> None:
    got = markdown_table(["a|b", "c"], [["x\ny", "1"]])
    assert got.splitlines()[0] == "| a\\|b |   c |"
    assert got.splitlines()[2] == "| x y  |   1 |"


@pytest.mark.parametrize(("header", "rows", "field"), [
    ([], [], "header"),
    (["a", "b"], [["1", "2"], ["1"]], "rows[1]"),
])
def test_markdown_table_bad_input(header: list[str], rows: list[list[str]], field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        markdown_table(header, rows)
    assert info.value.field == field


def cells(table: str) -> list[list[str]]:
    """Rows of stripped cells, the alignment rule dropped."""
    rows = [re.split(r"(?<!\\)\|", line)[1:-1] for line in table.splitlines()]
    return [[c.strip() for c in r] for i, r in enumerate(rows) if i != 1]


def full_metrics() -> dict[str, dict[str, dict[str, Any]]]:
    return {
        cat: {
            cmp: {"f1": Estimate(base + off, base + off - 0.05, base + off + 0.05),
                  "subset_accuracy": Estimate(base + off - 0.2, base + off - 0.3,
                                              base + off - 0.1)}
            for off, cmp in zip((0.0, 0.01, 0.02),
                                ("osm_vs_gt", "osm_vs_detection", "gt_vs_detection"),
                                strict=True)
        }
        for base, cat in ((0.9, "buildings"), (0.7, "paths"))
    }


def test_grounding_table_layout() -> None:
    got = cells(grounding_table(full_metrics()))
    assert got[0] == ["", "OSM vs GT F1", "OSM vs GT Subset acc.",
                      "OSM vs Detection F1", "OSM vs Detection Subset acc.",
                      "GT vs Detection F1", "GT vs Detection Subset acc."]
    assert got[1] == ["Buildings", "0.90 [0.85, 0.95]", "0.70 [0.60, 0.80]",
                      "0.91 [0.86, 0.96]", "0.71 [0.61, 0.81]",
                      "0.92 [0.87, 0.97]", "0.72 [0.62, 0.82]"]
    assert got[2][0] == "Paths" and got[2][1] == "0.70 [0.65, 0.75]"
    assert len(got) == 3


def test_grounding_table_missing_entries_and_bare_floats() -> None:
    got = cells(grounding_table({"paths": {"gt_vs_detection": {"f1": 0.5}}}, digits=1))
    assert got[1:] == [["Paths", "n/a", "n/a", "n/a", "n/a", "0.5", "n/a"]]


@pytest.mark.parametrize(("metrics", "field"), [
    ({"building": {}}, "metrics"),
    ({"paths": {"osm_vs_truth": {}}}, "metrics.paths"),
    ({"paths": {"osm_vs_gt": {"F1": 0.3}}}, "metrics.paths.osm_vs_gt"),
])
def test_grounding_table_rejects_unknown_keys(metrics: Any, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        grounding_table(metrics)
    assert info.value.field == field
    assert "valid:" in info.value.reason
