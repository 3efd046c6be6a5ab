"""``pgg eval`` end to end on a fresh argparse parser with the hand-made files."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from pgg.errors import InvalidInput, NotFound
from pgg.eval.cli import add_eval_command

DATA = Path(__file__).resolve().parents[2] / "data" / "eval"
ALL_FILES = ["--matches", str(DATA / "matches.jsonl"),
             "--descriptions", str(DATA / "descriptions.jsonl"),
             "--ratings", str(DATA / "rater_a.csv"), str(DATA / "rater_b.csv")]


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="pgg")
    add_eval_command(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["eval", *argv])
    code: int = args.func(args)
    return code


def test_markdown_is_the_default(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run([*ALL_FILES, "--resamples", "100"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("### Table I: grounding (4 windows, 95 % bootstrap CIs)\n")
    assert "| Any Error                  | 0.60 [0.23, 0.88] | 3/5 |" in out
    assert "| Wrong Entity  | rater_a vs rater_b |   5 |          0.62 |          0.80 |" in out


@pytest.mark.parametrize(("fmt", "marker"), [
    ("markdown", "| --------- |"), ("latex", r"\begin{tabular}"), ("json", '"table_i"')])
def test_each_format(capsys: pytest.CaptureFixture[str], fmt: str, marker: str) -> None:
    assert _run([*ALL_FILES, "--format", fmt, "--resamples", "100"]) == 0
    assert marker in capsys.readouterr().out


def test_json_seed_and_resamples_are_used_and_reproducible(
        capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--matches", str(DATA / "matches.jsonl"), "--format", "json"]
    _run([*argv, "--seed", "5", "--resamples", "300"])
    first = json.loads(capsys.readouterr().out)
    _run([*argv, "--seed", "5", "--resamples", "300"])
    assert json.loads(capsys.readouterr().out) == first
    assert (first["seed"], first["n_resamples"]) == (5, 300)
    assert first["table_ii"] is None and first["table_iii"] is None
    f1 = first["table_i"]["scores"]["paths"]["osm_vs_gt"]["f1"]
    assert f1["value"] == pytest.approx(6 / 7)
    assert f1["lo"] <= f1["value"] <= f1["hi"]


def test_digits(capsys: pytest.CaptureFixture[str]) -> None:
    _run(["--ratings", str(DATA / "rater_a.csv"), str(DATA / "rater_b.csv"), "--digits", "3"])
    assert "0.615" in capsys.readouterr().out  # 8/13


@pytest.mark.parametrize(("argv", "error", "match"), [
    ([], InvalidInput, "give matches, descriptions or ratings"),
    (["--ratings", str(DATA / "rater_a.csv")], InvalidInput, "two or more rater files"),
    (["--matches", str(DATA / "missing.jsonl")], NotFound, "missing.jsonl: no such file"),
    (["--descriptions", str(DATA / "rater_a.csv")], InvalidInput, r"rater_a\.csv:1: not JSON"),
    (["--matches", str(DATA / "matches.jsonl"), "--resamples", "0"], InvalidInput,
     "n_resamples: must be an integer >= 1"),
])
def test_bad_input_raises_for_the_pgg_main(argv: list[str], error: type[Exception],
                                           match: str) -> None:
    with pytest.raises(error, match=match):
        _run(argv)


def test_unknown_format_is_an_argparse_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        _run([*ALL_FILES, "--format", "html"])
    assert exc.value.code == 2
    assert "invalid choice: 'html'" in capsys.readouterr().err
