"""Reading and writing simulated recordings: ``windows.jsonl`` and ``truth.jsonl``.

``windows.jsonl`` holds one :meth:`Window.model_dump_json` per line, exactly the
body ``POST /v1/windows`` accepts; it may also be read gzipped
(``windows.jsonl.gz``). ``truth.jsonl`` holds one truth object per line, same
order and ``window_id``.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import os
from pathlib import Path
from typing import Any

from pgg.errors import InvalidInput, NotFound
from pgg.schemas import parse_window
from pgg.sim.scenario import Recording


def write_recording(rec: Recording, out_dir: str | Path) -> Path:
    """Write ``windows.jsonl`` and ``truth.jsonl`` into ``out_dir`` (created); returns it."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InvalidInput("out", f"{out} is a file, not a directory")
    names = ("truth.jsonl", "windows.jsonl")
    partials = [out / f".{name}.part-{os.getpid()}" for name in names]
    try:
        out.mkdir(parents=True, exist_ok=True)
        # both files are written beside their names and renamed when complete: an
        # interrupt or a full disk never leaves a short windows.jsonl that reads as a
        # whole recording, nor new windows beside an old run's truth
        lines = ((json.dumps(r, separators=(",", ":")) for r in rec.truth),
                 (w.model_dump_json() for w in rec.windows))
        for partial, rows in zip(partials, lines, strict=True):
            with partial.open("w", encoding="utf-8") as fh:
                for row in rows:
                    fh.write(row + "\n")
        for partial, name in zip(partials, names, strict=True):
            os.replace(partial, out / name)
    except OSError as exc:
        raise InvalidInput("out", f"cannot write {out}: {exc.strerror or exc}") from exc
    finally:
        for partial in partials:
            with contextlib.suppress(OSError):  # none to remove when out is not a folder
                partial.unlink(missing_ok=True)
    return out


def _lines(path: Path) -> list[str]:
    opener: Any = gzip.open if path.name.endswith(".gz") else open
    with opener(path, "rt", encoding="utf-8") as fh:
        return [line for line in fh if line.strip()]


def read_recording(directory: str | Path) -> Recording:
    """Read a recording written by :func:`write_recording`.

    Raises:
        NotFound: no ``windows.jsonl(.gz)`` or ``truth.jsonl`` in ``directory``.
        InvalidInput: a line that is not JSON or not a valid window (field
            ``windows.jsonl:<line>`` / ``truth.jsonl:<line>``).
    """
    d = Path(directory)
    candidates = [d / "windows.jsonl", d / "windows.jsonl.gz"]
    win_path = next((p for p in candidates if p.is_file()), None)
    if win_path is None:
        raise NotFound(f"no windows.jsonl or windows.jsonl.gz in {d}")
    truth_path = next((p for p in (d / "truth.jsonl", d / "truth.jsonl.gz") if p.is_file()),
                      None)
    if truth_path is None:
        raise NotFound(f"no truth.jsonl or truth.jsonl.gz in {d}")
    windows, truth = [], []
    for n, line in enumerate(_lines(win_path), start=1):
        try:
            data = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InvalidInput(f"{win_path.name}:{n}", f"not JSON: {exc.msg}") from exc
        try:
            windows.append(parse_window(data))
        except InvalidInput as exc:
            raise InvalidInput(f"{win_path.name}:{n}.{exc.field}", exc.reason) from exc
    for n, line in enumerate(_lines(truth_path), start=1):
        try:
            truth.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise InvalidInput(f"truth.jsonl:{n}", f"not JSON: {exc.msg}") from exc
    if len(truth) != len(windows):
        raise InvalidInput("truth.jsonl", f"has {len(truth)} records for {len(windows)} windows")
    return Recording(windows=windows, truth=truth)
