"""Read the input files of ``pgg eval`` into :mod:`pgg.eval.report` records.

Every problem is an :class:`~pgg.errors.InvalidInput` whose field names the
file, the line and the field, e.g. ``matches.jsonl:3: buildings.truth``; a
missing file is :class:`~pgg.errors.NotFound`.

Matches (Table I), JSON Lines, one window per line::

    {"window_id": "w1",
     "buildings": {"predicted": ["way/1"], "truth": ["way/1"], "detected": ["way/1"]},
     "paths": {"predicted": [], "truth": ["way/7"]},
     "counts": {"predicted": {"car": 2}, "truth": {"car": 3}}}

``buildings``, ``paths`` and ``counts`` are each optional but, when given,
given in every window; ``detected`` (the true ids of the objects the detector
found) adds the OSM-vs-Detection and GT-vs-Detection comparisons. Ids are
strings or integers.

Descriptions (Table II), JSON Lines, one description per line::

    {"window_id": "w1", "text": "...", "facts": [<pgg Fact>, ...],
     "counts": {"car": 3}, "labels": {"Wrong Entity": 0}}

``facts``, ``counts`` and ``labels`` (manual 0/1 error labels) are optional.

Ratings (Table III), CSV with a header, one file per rater (named by its
file stem), one row per rated window and category::

    window_id,category,label
    w1,Wrong Entity,1

Further columns are ignored. Blank JSONL lines are skipped.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Hashable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from pgg.errors import InvalidInput, NotFound
from pgg.eval.report import (
    ROLES,
    DescriptionRecord,
    EvalReport,
    MatchRecord,
    Ratings,
    agreement_table,
    error_table,
    grounding_table,
)
from pgg.eval.tables import CATEGORIES
from pgg.schemas import Fact, error_loc, field_path

RATING_COLUMNS = ("window_id", "category", "label")


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise NotFound(f"{path}: no such file") from exc
    except UnicodeDecodeError as exc:
        raise InvalidInput(str(path), f"not UTF-8 text ({exc.reason} at byte {exc.start})") \
            from exc
    except OSError as exc:
        raise InvalidInput(str(path), f"cannot read ({exc.strerror or exc})") from exc


def _jsonl(path: Path) -> Iterator[tuple[str, dict[str, Any]]]:
    """(``file:line`` prefix, object) per non-blank line."""
    n = 0
    for lineno, line in enumerate(_read_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{path}:{lineno}"
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InvalidInput(where, f"not JSON ({exc.msg} at column {exc.colno})") from exc
        if not isinstance(obj, dict):
            raise InvalidInput(where, f"expected a JSON object, got {type(obj).__name__}")
        n += 1
        yield where, obj
    if n == 0:
        raise InvalidInput(str(path), "holds no records")


def _window_id(where: str, obj: Mapping[str, Any], seen: set[str]) -> str:
    wid = obj.get("window_id")
    if not isinstance(wid, str) or not wid:
        raise InvalidInput(f"{where}: window_id", f"expected a non-empty string, got {wid!r}")
    if wid in seen:
        raise InvalidInput(f"{where}: window_id", f"{wid!r} appears twice")
    seen.add(wid)
    return wid


def _check_keys(where: str, obj: Mapping[str, Any], allowed: Sequence[str]) -> None:
    unknown = sorted(set(obj) - set(allowed))
    if unknown:
        raise InvalidInput(f"{where}: {unknown[0]}", f"unknown field; valid: {', '.join(allowed)}")


def _ids(where: str, value: Any) -> frozenset[Hashable]:
    if not isinstance(value, list):
        raise InvalidInput(where, f"expected a list of OSM ids, got {type(value).__name__}")
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, str | int):
            raise InvalidInput(f"{where}[{i}]", f"expected a string or integer id, got {x!r}")
    return frozenset(value)


def _counts(where: str, value: Any) -> dict[str, int]:
    if not isinstance(value, dict):
        raise InvalidInput(where, f"expected an object of class -> count, got "
                                  f"{type(value).__name__}")
    for k, v in value.items():
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise InvalidInput(f"{where}.{k}", f"expected a non-negative integer, got {v!r}")
    return dict(value)


def read_matches(path: str | Path) -> list[MatchRecord]:
    """Table I input (format in the module docstring)."""
    seen: set[str] = set()
    out = []
    for where, obj in _jsonl(Path(path)):
        _check_keys(where, obj, ("window_id", *CATEGORIES, "counts"))
        wid = _window_id(where, obj, seen)
        sets: dict[str, dict[str, frozenset[Hashable]]] = {}
        for cat in CATEGORIES:
            if cat not in obj:
                continue
            block = obj[cat]
            if not isinstance(block, dict):
                raise InvalidInput(f"{where}: {cat}", "expected an object with predicted, "
                                                      "truth and optionally detected")
            _check_keys(f"{where}: {cat}", block, ROLES)
            for role in ("predicted", "truth"):
                if role not in block:
                    raise InvalidInput(f"{where}: {cat}.{role}", "missing")
            sets[cat] = {role: _ids(f"{where}: {cat}.{role}", block[role])
                         for role in ROLES if role in block}
        pred = truth = None
        if "counts" in obj:
            block = obj["counts"]
            if not isinstance(block, dict) or set(block) != {"predicted", "truth"}:
                raise InvalidInput(f"{where}: counts",
                                   "expected an object with exactly predicted and truth")
            pred = _counts(f"{where}: counts.predicted", block["predicted"])
            truth = _counts(f"{where}: counts.truth", block["truth"])
        out.append(MatchRecord(wid, sets, pred, truth))
    return out


def _fact(where: str, value: Any) -> Fact:
    try:
        return Fact.model_validate(value)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise InvalidInput(field_path(error_loc(first), where), first["msg"]) from exc


def read_descriptions(path: str | Path) -> list[DescriptionRecord]:
    """Table II input (format in the module docstring)."""
    seen: set[str] = set()
    out = []
    for where, obj in _jsonl(Path(path)):
        _check_keys(where, obj, ("window_id", "text", "facts", "counts", "labels"))
        wid = _window_id(where, obj, seen)
        text = obj.get("text")
        if not isinstance(text, str):
            raise InvalidInput(f"{where}: text", f"expected a string, got {text!r}")
        raw_facts = obj.get("facts", [])
        if not isinstance(raw_facts, list):
            raise InvalidInput(f"{where}: facts", "expected a list of facts")
        facts = [_fact(f"{where}: facts[{i}]", f) for i, f in enumerate(raw_facts)]
        counts = _counts(f"{where}: counts", obj.get("counts", {}))
        labels = obj.get("labels", {})
        if not isinstance(labels, dict):
            raise InvalidInput(f"{where}: labels", "expected an object of category -> 0/1")
        for k, v in labels.items():
            if isinstance(v, bool) or v not in (0, 1):
                raise InvalidInput(f"{where}: labels.{k}", f"expected 0 or 1, got {v!r}")
        out.append(DescriptionRecord(wid, text, facts, counts, labels))
    return out


def _rater_names(paths: Sequence[Path]) -> list[str]:
    stems = [p.stem for p in paths]
    if len(set(stems)) == len(stems):
        return stems
    return [str(p) for p in paths]


def read_ratings(paths: Sequence[str | Path]) -> Ratings:
    """Table III input: one CSV per rater (format in the module docstring).

    Raises:
        InvalidInput: fewer than two files, the same file twice, a missing
            column, an empty cell, a label other than 0/1 or a duplicate row.
    """
    files = [Path(p) for p in paths]
    if len(files) < 2:
        raise InvalidInput("ratings", f"need two or more rater files, got {len(files)}")
    if len({p.resolve() for p in files}) != len(files):
        raise InvalidInput("ratings", "the same file is given twice")
    out: dict[str, dict[tuple[str, str], int]] = {}
    for name, path in zip(_rater_names(files), files, strict=True):
        reader = csv.DictReader(io.StringIO(_read_text(path), newline=""))
        absent = [c for c in RATING_COLUMNS if c not in (reader.fieldnames or [])]
        if absent:
            raise InvalidInput(f"{path}:1", f"missing column(s) {', '.join(absent)}; "
                                            f"expected {','.join(RATING_COLUMNS)}")
        labels: dict[tuple[str, str], int] = {}
        for row in reader:
            where = f"{path}:{reader.line_num}"
            cells = {c: (row.get(c) or "").strip() for c in RATING_COLUMNS}
            for c, v in cells.items():
                if not v:
                    raise InvalidInput(f"{where}: {c}", "empty")
            if cells["label"] not in ("0", "1"):
                raise InvalidInput(f"{where}: label", f"expected 0 or 1, got {cells['label']!r}")
            key = (cells["window_id"], cells["category"])
            if key in labels:
                raise InvalidInput(where, f"window {key[0]!r} category {key[1]!r} rated twice")
            labels[key] = int(cells["label"])
        if not labels:
            raise InvalidInput(str(path), "holds no ratings")
        out[name] = labels
    return out


def report_from_files(matches: str | Path | None = None,
                      descriptions: str | Path | None = None,
                      ratings: Sequence[str | Path] = (), *, seed: int = 0,
                      n_resamples: int = 2000) -> EvalReport:
    """Tables I-III from whichever files are given.

    Raises:
        InvalidInput: no file at all, or any problem of a file or its records.
    """
    if matches is None and descriptions is None and not ratings:
        raise InvalidInput("inputs", "give matches, descriptions or ratings files")
    return EvalReport(
        grounding=(grounding_table(read_matches(matches), seed=seed, n_resamples=n_resamples)
                   if matches is not None else None),
        errors=error_table(read_descriptions(descriptions)) if descriptions is not None
        else None,
        agreement=agreement_table(read_ratings(ratings)) if ratings else None,
        seed=seed, n_resamples=n_resamples)
