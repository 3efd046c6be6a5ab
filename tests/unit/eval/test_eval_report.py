"""Tables I-III from the hand-made files in tests/data/eval, against hand-worked
numbers (comments) and independent oracles (sklearn kappa, statsmodels Wilson)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from sklearn.metrics import cohen_kappa_score
from statsmodels.stats.proportion import proportion_confint

from pgg.errors import InvalidInput, NotFound
from pgg.eval import Estimate, f1_with_ci, subset_accuracy_with_ci
from pgg.eval.files import read_descriptions, read_matches, read_ratings, report_from_files
from pgg.eval.render import latex_escape, render, report_dict
from pgg.eval.report import (
    DescriptionRecord,
    MatchRecord,
    agreement_table,
    error_table,
    grounding_table,
    mentions,
    mentions_count,
    missing_items,
)
from pgg.schemas import Fact

DATA = Path(__file__).resolve().parents[2] / "data" / "eval"
MATCHES = DATA / "matches.jsonl"
DESCRIPTIONS = DATA / "descriptions.jsonl"
RATERS = [DATA / "rater_a.csv", DATA / "rater_b.csv"]


# --- Table I -----------------------------------------------------------------

# Per window (TP, FP, FN); F1 = 2TP / (2TP + FP + FN) of the sums; subset = exact windows / 4.
#   buildings osm_vs_gt:        w1 (2,0,0) w2 (1,0,1) w3 (0,1,1) w4 (0,0,0) -> 6/9, 2/4
#   buildings osm_vs_detection: w1 (2,0,0) w2 (1,0,0) w3 (0,1,1) w4 (0,0,0) -> 6/8, 3/4
#   buildings gt_vs_detection:  w1 (2,0,0) w2 (1,0,1) w3 (1,0,0) w4 (0,0,0) -> 8/9, 3/4
#   paths osm_vs_gt:            w1 (1,0,0) w2 (0,0,1) w3 (1,0,0) w4 (1,0,0) -> 6/7, 3/4
# Count MAE: car |2-3|+|1-1|+|0-2|+|0-0| = 3 -> 0.75; bicycle 0+1+0+3 = 4 -> 1.0
HAND_TABLE_I = {
    ("buildings", "osm_vs_gt"): (6 / 9, 2 / 4),
    ("buildings", "osm_vs_detection"): (6 / 8, 3 / 4),
    ("buildings", "gt_vs_detection"): (8 / 9, 3 / 4),
    ("paths", "osm_vs_gt"): (6 / 7, 3 / 4),
}


def test_table_i_reproduces_hand_computed_values() -> None:
    t = grounding_table(read_matches(MATCHES), seed=3, n_resamples=300)
    assert t.n_windows == 4
    got = {(cat, cmp): (s.f1.value, s.subset_accuracy.value)
           for cat, by in t.scores.items() for cmp, s in by.items()}
    assert got.keys() == HAND_TABLE_I.keys()  # paths have no `detected`: one comparison
    for key, (f1, acc) in HAND_TABLE_I.items():
        assert got[key] == pytest.approx((f1, acc), abs=1e-12)
    assert t.count_mae == {"bicycle": 1.0, "car": 0.75}


def test_table_i_intervals_are_the_seeded_bootstrap_of_the_metrics() -> None:
    recs = read_matches(MATCHES)
    t = grounding_table(recs, seed=7, n_resamples=500)
    preds = [r.sets["buildings"]["predicted"] for r in recs]
    truths = [r.sets["buildings"]["truth"] for r in recs]
    s = t.scores["buildings"]["osm_vs_gt"]
    assert s.f1 == f1_with_ci(preds, truths, n_resamples=500, seed=7)
    assert s.subset_accuracy == subset_accuracy_with_ci(preds, truths, n_resamples=500, seed=7)
    assert grounding_table(recs, seed=7, n_resamples=500) == t  # same seed, same table


def test_table_i_interval_collapses_when_every_window_is_alike() -> None:
    # each window: TP 1, FP 1, FN 0 -> F1 2/3 in every resample; never exact -> 0
    rec = MatchRecord("w", {"buildings": {"predicted": frozenset({"a", "b"}),
                                          "truth": frozenset({"a"})}})
    t = grounding_table([rec] * 5, n_resamples=50)
    s = t.scores["buildings"]["osm_vs_gt"]
    assert s.f1 == pytest.approx(Estimate(2 / 3, 2 / 3, 2 / 3))
    assert s.subset_accuracy == Estimate(0.0, 0.0, 0.0)
    assert t.count_mae == {}


def test_table_i_detected_in_some_windows_only_is_rejected() -> None:
    full = {"predicted": frozenset({"a"}), "truth": frozenset({"a"})}
    recs = [MatchRecord("w1", {"buildings": {**full, "detected": frozenset()}}),
            MatchRecord("w2", {"buildings": full})]
    with pytest.raises(InvalidInput, match=r"window 'w2'.*detected"):
        grounding_table(recs)


# --- Table II ----------------------------------------------------------------

# d1 states everything; d2 leaves out building Post, surface asphalt and Person_02
# ("Two cars" states the count 2); d3 states "twenty-one" bicycles but 4, not 14,
# cars; d4 says "13 dogs" for 3 dogs and is labelled Wrong Entity; d5 has nothing to
# state (persons are not objects, zero counts are not checked).
#   buildings 1/5, paths 1/5, persons 1/5, objects 2/5, Wrong Entity 1/5, any 3/5
HAND_TABLE_II = [("Not Included All Buildings", 1), ("Not Included All Paths", 1),
                 ("Not Included All Persons", 1), ("Not Included All Objects", 2),
                 ("Wrong Entity", 1)]


def test_table_ii_reproduces_hand_counts_with_statsmodels_wilson() -> None:
    t = error_table(read_descriptions(DESCRIPTIONS))
    assert t.n_descriptions == 5
    assert [(p.label, p.k, p.n) for p in t.categories] == [(c, k, 5) for c, k in HAND_TABLE_II]
    assert (t.any_error.k, t.any_error.n) == (3, 5)
    for p in (*t.categories, t.any_error):
        lo, hi = proportion_confint(p.k, p.n, alpha=0.05, method="wilson")
        assert (p.lo, p.hi) == pytest.approx((lo, hi), abs=1e-12)
    assert t.missing == {"d2": {"buildings": ["Post"], "paths": ["asphalt footway"],
                                "persons": ["Person_02"]},
                         "d3": {"objects": ["14 car"]}, "d4": {"objects": ["3 dog"]}}


@pytest.mark.parametrize(("text", "phrase", "found"), [
    ("near Rathaus Vaduz.", "Rathaus Vaduz", True),
    ("near rathaus  vaduz", "Rathaus Vaduz", True),
    ("a living street", "living_street", True),
    ("a living_street", "living_street", True),
    ("Person_010 walks", "Person_01", False),
    ("the Postamt", "Post", False),
    ("Städtle", "städtle", True),
    ("anything", " ", False),
])
def test_mentions(text: str, phrase: str, found: bool) -> None:
    assert mentions(text, phrase) is found


@pytest.mark.parametrize(("text", "n", "found"), [
    ("3 cars", 3, True), ("13 cars", 3, False), ("at 3.5 km/h", 3, False),
    ("cars: 3.", 3, True), ("three cars", 3, True), ("Three", 3, True),
    ("twenty-one", 21, True), ("twenty one", 21, True), ("twenty", 21, False),
    ("forty", 40, True), ("120 cars", 120, True), ("1,200", 200, False),
    ("none", 0, False), ("zero cars", 0, True),
])
def test_mentions_count(text: str, n: int, found: bool) -> None:
    assert mentions_count(text, n) is found


@pytest.mark.parametrize(("usage", "text", "missing"), [
    ("unclassified", "along an asphalt minor road", []),    # the template's phrase
    ("unclassified", "along an asphalt unclassified road", []),  # the OSM value
    ("unclassified", "along an asphalt road", ["asphalt unclassified"]),
    ("service", "along an asphalt service road", []),
    ("living_street", "along an asphalt living street", []),
])
def test_missing_items_reads_a_usage_as_its_phrase_or_its_value(
        usage: str, text: str, missing: list[str]) -> None:
    facts = [Fact(kind="path", track_id="robot", osm_id="way/1", usage=usage,
                  surface="asphalt")]
    assert missing_items(text, facts, {})["paths"] == missing


def test_missing_items_path_without_usage_checks_its_surface() -> None:
    facts = [Fact(kind="path", track_id="p", surface="gravel"), Fact(kind="path", track_id="q")]
    assert missing_items("a path", facts, {})["paths"] == ["gravel"]
    assert missing_items("gravel path", facts, {})["paths"] == []


def test_table_ii_manual_label_named_like_an_automatic_one_is_rejected() -> None:
    rec = DescriptionRecord("d", "x", labels={"Not Included All Paths": 1})
    with pytest.raises(InvalidInput, match="computed from the texts"):
        error_table([rec])


# --- Table III ---------------------------------------------------------------

# Wrong Entity a = 1 0 0 1 0, b = 1 1 0 1 0: p_o = 4/5, p_e = .4*.6 + .6*.4 = .48,
#   kappa = .32/.52 = 8/13.   Hallucination a = 0 1 0, b = 0 1 1: p_o = 2/3,
#   p_e = 1/3*2/3 + 2/3*1/3 = 4/9, kappa = (2/9)/(5/9) = 0.4.
def test_table_iii_reproduces_hand_kappa_and_sklearn() -> None:
    ratings = read_ratings(RATERS)
    t = agreement_table(ratings)
    assert t.raters == ["rater_a", "rater_b"]
    got = {r.category: (r.n_items, r.kappa, r.raw_agreement) for r in t.rows}
    assert got["Wrong Entity"] == pytest.approx((5, 8 / 13, 4 / 5))
    assert got["Hallucination"] == pytest.approx((3, 0.4, 2 / 3))
    for r in t.rows:
        keys = sorted(k for k in ratings["rater_a"] if k[1] == r.category)
        sk = cohen_kappa_score([ratings["rater_a"][k] for k in keys],
                               [ratings["rater_b"][k] for k in keys])
        assert r.kappa == pytest.approx(sk, abs=1e-12)


def test_table_iii_pairwise_for_three_raters() -> None:
    t = agreement_table(read_ratings([*RATERS, DATA / "rater_c.csv"]))  # c copies a
    pairs = [(r.category, r.rater_a, r.rater_b, round(r.kappa, 6)) for r in t.rows]
    assert pairs == [
        ("Hallucination", "rater_a", "rater_b", 0.4),
        ("Hallucination", "rater_a", "rater_c", 1.0),
        ("Hallucination", "rater_b", "rater_c", 0.4),
        ("Wrong Entity", "rater_a", "rater_b", round(8 / 13, 6)),
        ("Wrong Entity", "rater_a", "rater_c", 1.0),
        ("Wrong Entity", "rater_b", "rater_c", round(8 / 13, 6)),
    ]


def test_table_iii_raters_with_different_items_are_rejected() -> None:
    ratings = {"a": {("w1", "X"): 1, ("w2", "X"): 0}, "b": {("w1", "X"): 1}}
    with pytest.raises(InvalidInput, match="only a rated window 'w2' category 'X'"):
        agreement_table(ratings)


# --- rendering ---------------------------------------------------------------

@pytest.fixture(scope="module")
def report() -> Any:
    return report_from_files(MATCHES, DESCRIPTIONS, RATERS, seed=0, n_resamples=200)


def test_markdown_table_iii_exact(report: Any) -> None:
    md = render(report, "markdown")
    assert (
        "### Table III: rater agreement (2 raters)\n\n"
        "| Category      |             Raters |   n | Cohen's kappa | Raw agreement |\n"
        "| ------------- | -----------------: | --: | ------------: | ------------: |\n"
        "| Hallucination | rater_a vs rater_b |   3 |          0.40 |          0.67 |\n"
        "| Wrong Entity  | rater_a vs rater_b |   5 |          0.62 |          0.80 |\n"
    ) in md
    # Wilson 1/5: statsmodels gives [0.0362, 0.6245]
    assert "| Not Included All Buildings | 0.20 [0.04, 0.62] | 1/5 |" in md
    assert md.index("Table I:") < md.index("Table II:") < md.index("Table III:")
    assert "| car     |      0.75 |" in md


def test_latex_escapes_and_is_a_tabular(report: Any) -> None:
    tex = render(report, "latex")
    assert tex.count(r"\begin{tabular}") == tex.count(r"\end{tabular}") == 4
    assert r"Hallucination & rater\_a vs rater\_b & 3 & 0.40 & 0.67 \\" in tex
    assert r"\begin{tabular}{lrrrr}" in tex
    assert "rater_a" not in tex
    assert latex_escape(r"a_b & 50% #1 $x$ {y} ~ ^ \ ") == (
        r"a\_b \& 50\% \#1 \$x\$ \{y\} \textasciitilde{} \textasciicircum{} "
        r"\textbackslash{} ")


def test_json_carries_full_precision(report: Any) -> None:
    data = json.loads(render(report, "json"))
    assert data == json.loads(json.dumps(report_dict(report)))
    assert data["seed"] == 0 and data["n_resamples"] == 200
    cell = data["table_i"]["scores"]["buildings"]["gt_vs_detection"]
    assert cell["f1"]["value"] == pytest.approx(8 / 9)
    assert cell["n_windows"] == 4
    assert data["table_i"]["count_mae"] == {"bicycle": 1.0, "car": 0.75}
    assert data["table_ii"]["any_error"]["k"] == 3
    kappas = {r["category"]: r["kappa"] for r in data["table_iii"]["rows"]}
    assert kappas["Wrong Entity"] == pytest.approx(8 / 13)


def test_tables_without_input_are_left_out() -> None:
    only = report_from_files(ratings=RATERS)
    assert "Table I:" not in render(only, "markdown")
    data = json.loads(render(only, "json"))
    assert data["table_i"] is None and data["table_ii"] is None
    with pytest.raises(InvalidInput, match="give matches, descriptions or ratings"):
        report_from_files()


def test_unknown_format_names_the_valid_ones(report: Any) -> None:
    with pytest.raises(InvalidInput, match="valid: markdown, latex, json"):
        render(report, "html")


# --- bad files ---------------------------------------------------------------

GOOD_WINDOW = '{"window_id": "w1", "buildings": {"predicted": [], "truth": []}}'


@pytest.mark.parametrize(("line2", "match"), [
    ("{not json", r"m\.jsonl:2: not JSON"),
    ("[1, 2]", r"m\.jsonl:2: expected a JSON object, got list"),
    ('{"buildings": {"predicted": [], "truth": []}}', r"m\.jsonl:2: window_id: expected"),
    (GOOD_WINDOW, r"m\.jsonl:2: window_id: 'w1' appears twice"),
    ('{"window_id": "w2", "buildings": {"predicted": "way/1", "truth": []}}',
     r"m\.jsonl:2: buildings\.predicted: expected a list"),
    ('{"window_id": "w2", "buildings": {"predicted": [1.5], "truth": []}}',
     r"m\.jsonl:2: buildings\.predicted\[0\]: expected a string or integer"),
    ('{"window_id": "w2", "buildings": {"predicted": []}}', r"m\.jsonl:2: buildings\.truth"),
    ('{"window_id": "w2", "buildings": {"predicted": [], "truth": [], "seen": []}}',
     r"m\.jsonl:2: buildings: seen: unknown field"),
    ('{"window_id": "w2", "building": {}}', r"m\.jsonl:2: building: unknown field"),
    ('{"window_id": "w2", "buildings": {"predicted": [], "truth": []}, '
     '"counts": {"predicted": {"car": -1}, "truth": {}}}',
     r"m\.jsonl:2: counts\.predicted\.car: expected a non-negative integer"),
    ('{"window_id": "w2", "buildings": {"predicted": [], "truth": []}, '
     '"counts": {"predicted": {}}}', r"m\.jsonl:2: counts: expected an object with exactly"),
])
def test_bad_matches_name_file_line_and_field(tmp_path: Path, line2: str, match: str) -> None:
    path = tmp_path / "m.jsonl"
    path.write_text(GOOD_WINDOW + "\n" + line2 + "\n", encoding="utf-8")
    with pytest.raises(InvalidInput, match=match):
        read_matches(path)


@pytest.mark.parametrize(("line", "match"), [
    ('{"window_id": "d1"}', r"d\.jsonl:1: text: expected a string"),
    ('{"window_id": "d1", "text": "x", "facts": [{"kind": "tree", "track_id": "t"}]}',
     r"d\.jsonl:1: facts\[0\]\.kind"),
    ('{"window_id": "d1", "text": "x", "facts": [{"kind": "person"}]}',
     r"d\.jsonl:1: facts\[0\]\.track_id"),
    ('{"window_id": "d1", "text": "x", "labels": {"Wrong Entity": 2}}',
     r"d\.jsonl:1: labels\.Wrong Entity: expected 0 or 1"),
    ('{"window_id": "d1", "text": "x", "counts": {"car": "3"}}',
     r"d\.jsonl:1: counts\.car: expected a non-negative integer"),
])
def test_bad_descriptions_name_file_line_and_field(tmp_path: Path, line: str,
                                                   match: str) -> None:
    path = tmp_path / "d.jsonl"
    path.write_text(line + "\n", encoding="utf-8")
    with pytest.raises(InvalidInput, match=match):
        read_descriptions(path)


@pytest.mark.parametrize(("body", "match"), [
    ("window_id,category\nw1,X\n", r"b\.csv:1: missing column\(s\) label"),
    ("window_id,category,label\nw1,X,yes\n", r"b\.csv:2: label: expected 0 or 1, got 'yes'"),
    ("window_id,category,label\nw1,X,1\n,X,0\n", r"b\.csv:3: window_id: empty"),
    ("window_id,category,label\nw1,X,1\nw1,X,0\n", r"b\.csv:3: window 'w1' category 'X' "
                                                   "rated twice"),
    ("window_id,category,label\n", r"b\.csv: holds no ratings"),
])
def test_bad_ratings_name_file_and_line(tmp_path: Path, body: str, match: str) -> None:
    (tmp_path / "a.csv").write_text("window_id,category,label\nw1,X,1\n", encoding="utf-8")
    (tmp_path / "b.csv").write_text(body, encoding="utf-8")
    with pytest.raises(InvalidInput, match=match):
        read_ratings([tmp_path / "a.csv", tmp_path / "b.csv"])


def test_ratings_need_two_distinct_files(tmp_path: Path) -> None:
    with pytest.raises(InvalidInput, match="two or more rater files, got 1"):
        read_ratings([RATERS[0]])
    with pytest.raises(InvalidInput, match="same file is given twice"):
        read_ratings([RATERS[0], RATERS[0]])


def test_empty_missing_and_binary_files(tmp_path: Path) -> None:
    (tmp_path / "empty.jsonl").write_text("\n\n", encoding="utf-8")
    with pytest.raises(InvalidInput, match=r"empty\.jsonl: holds no records"):
        read_matches(tmp_path / "empty.jsonl")
    with pytest.raises(NotFound, match=r"nope\.jsonl: no such file"):
        read_matches(tmp_path / "nope.jsonl")
    (tmp_path / "bin.jsonl").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InvalidInput, match=r"bin\.jsonl: not UTF-8"):
        read_descriptions(tmp_path / "bin.jsonl")
