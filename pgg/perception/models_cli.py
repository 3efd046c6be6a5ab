"""``pgg models check [--dir DIR] [--models NAMES] [--providers P] [--json]``.

Loads each named model from the model directory (default: ``$PGG_MODEL_DIR``,
read when the command runs) exactly as the perception stage would, checks it
against its contract, and prints one line per model: ``ok`` with its files
and providers, or the problem. Exit code 0 when every model loads, 2 otherwise
(also for a missing directory or an unknown model name).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pgg.errors import PggError

if TYPE_CHECKING:  # onnxruntime, cv2 and scipy load only when the command runs
    from pgg.perception.models import ModelFiles
    from pgg.perception.runners import RunnerConfig

MODEL_DIR_ENV = "PGG_MODEL_DIR"


def _files_of(name: str, files: ModelFiles) -> list[str]:
    """The file names model ``name`` is loaded from."""
    return {"detector": [files.detector, files.vocab],
            "segmenter": [files.sam_encoder, files.sam_decoder],
            "stereo": [files.stereo], "reid": [files.reid]}[name]


def check_models(model_dir: Path, names: list[str], config: RunnerConfig,
                 files: ModelFiles | None = None) -> dict[str, dict[str, Any]]:
    """Per model name: ``{"ok": bool, "files": [...], "providers": [...]}`` or ``"error"``."""
    from pgg.perception.models import ModelFiles, load_model

    files = files or ModelFiles()
    report: dict[str, dict[str, Any]] = {}
    for name in names:
        entry: dict[str, Any] = {"files": _files_of(name, files)}
        try:
            adapter = load_model(name, model_dir, config, files)
        except PggError as exc:
            entry.update(ok=False, error=exc.message)
        else:
            entry.update(ok=True, providers=adapter.runners[0].providers)
        report[name] = entry
    return report


def _check(args: argparse.Namespace) -> int:
    """``models check``: load each model, print the report, return the exit code."""
    import onnxruntime as ort

    from pgg.perception.models import MODEL_NAMES
    from pgg.perception.runners import RunnerConfig, resolve_providers

    model_dir = args.dir or os.environ.get(MODEL_DIR_ENV)
    if not model_dir:
        print(f"error: no model directory: pass --dir or set {MODEL_DIR_ENV}", file=sys.stderr)
        return 2
    names = ([n.strip() for n in args.models.split(",") if n.strip()] if args.models
             else list(MODEL_NAMES))
    unknown = [n for n in names if n not in MODEL_NAMES]
    if unknown or not names:
        print(f"error: unknown model {', '.join(unknown) or '(none given)'}; valid: "
              f"{', '.join(MODEL_NAMES)}", file=sys.stderr)
        return 2
    try:
        providers: str | tuple[str, ...] = (
            "auto" if args.providers == "auto"
            else tuple(p.strip() for p in args.providers.split(",") if p.strip()))
        config = RunnerConfig(providers=providers)
        resolve_providers(config.providers, ort.get_available_providers())
    except PggError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return 2
    report = check_models(Path(model_dir), names, config)
    if args.json:
        print(json.dumps({"dir": str(model_dir), "models": report}, indent=2))
    else:
        print(f"model directory: {model_dir}")
        for name, entry in report.items():
            if entry["ok"]:
                print(f"  {name:<10} ok    {', '.join(entry['files'])} "
                      f"({', '.join(entry['providers'])})")
            else:
                print(f"  {name:<10} FAIL  {entry['error']}")
    return 0 if all(e["ok"] for e in report.values()) else 2


def add_models_command(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``models check`` to a top-level ``pgg`` parser's subparsers.

    The leaf command sets ``func(args) -> int`` (0 all models ok, 2 any failure).
    """
    models = subparsers.add_parser("models", help="check the learned perception models")
    sub = models.add_subparsers(dest="models_command", required=True)
    check = sub.add_parser("check", help="load each model and check it against its contract")
    check.add_argument("--dir", default=None,
                       help=f"model directory (default: ${MODEL_DIR_ENV})")
    check.add_argument("--models", default=None,
                       help="comma-separated subset of detector,segmenter,stereo,reid "
                            "(default: all)")
    check.add_argument("--providers", default="auto",
                       help="'auto' or comma-separated onnxruntime providers")
    check.add_argument("--json", action="store_true", help="print the report as JSON")
    check.set_defaults(func=_check)


def main(argv: list[str] | None = None) -> int:
    """``models`` commands on their own (what ``pgg models ...`` runs), for scripts and tests."""
    parser = argparse.ArgumentParser(prog="pgg")
    add_models_command(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    code: int = args.func(args)
    return code
