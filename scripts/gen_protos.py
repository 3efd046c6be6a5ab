"""Regenerate the gRPC Python stubs in ``services/gateway/pb`` from ``proto/pgg/v1``.

The ``.proto`` files are the source of truth; the stubs are generated with the
``protoc`` bundled in ``grpcio-tools`` (so no system protoc is needed) and
committed. The output depends only on the ``.proto`` files and the
grpcio-tools version, so a run on any machine gives the same bytes.

protoc names the modules after the proto package (``pgg.v1``), which would
shadow the ``pgg`` Python package; the imports between the generated modules
are rewritten to ``services.gateway.pb`` and the files are written flat.

Usage::

    .venv/bin/python scripts/gen_protos.py            # rewrite services/gateway/pb
    .venv/bin/python scripts/gen_protos.py --check    # exit 1 if the stubs are stale
    .venv/bin/python scripts/gen_protos.py --out DIR  # write elsewhere (tests)
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from importlib import resources
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROTO_ROOT = ROOT / "proto"
PROTO_PACKAGE = "pgg/v1"
OUT_DIR = ROOT / "services" / "gateway" / "pb"
PY_PACKAGE = "services.gateway.pb"
GENERATED_SUFFIXES = ("_pb2.py", "_pb2.pyi", "_pb2_grpc.py")
INIT_TEXT = (
    '"""Generated gRPC stubs of proto/pgg/v1 (do not edit; run scripts/gen_protos.py)."""\n'
)
GENERATED_MARKERS = ("# ruff: noqa\n", "# mypy: ignore-errors\n")
_IMPORT = re.compile(r"^from pgg\.v1 import ", re.MULTILINE)
_MODULE_NAME = re.compile(r"'pgg\.v1\.(\w+_pb2)'")
_LEFT_OVER = re.compile(r"^\s*(from|import) pgg\.v1\b", re.MULTILINE)


def proto_files() -> list[Path]:
    """The ``.proto`` sources, sorted so protoc sees them in a stable order."""
    files = sorted((PROTO_ROOT / PROTO_PACKAGE).glob("*.proto"))
    if not files:
        raise SystemExit(f"no .proto files under {PROTO_ROOT / PROTO_PACKAGE}")
    return files


def _run_protoc(work: Path) -> None:
    from grpc_tools import protoc

    well_known = resources.files("grpc_tools") / "_proto"
    args = [
        "grpc_tools.protoc",
        f"--proto_path={PROTO_ROOT}",
        f"--proto_path={well_known}",
        f"--python_out={work}",
        f"--pyi_out={work}",
        f"--grpc_python_out={work}",
        *(str(p) for p in proto_files()),
    ]
    if protoc.main(args) != 0:
        raise SystemExit("protoc failed (see its message above)")


def _mark_generated(text: str) -> str:
    """Exempt the file from ruff and mypy by itself (they lint code, not protoc's output)."""
    lines = text.splitlines(keepends=True)
    at = 1 if lines and lines[0].startswith("# -*- coding") else 0
    return "".join([*lines[:at], *GENERATED_MARKERS, *lines[at:]])


def render() -> dict[str, bytes]:
    """Generate the stubs in memory: file name -> contents."""
    with tempfile.TemporaryDirectory(prefix="pgg-protoc-") as tmp:
        work = Path(tmp)
        _run_protoc(work)
        files = {"__init__.py": INIT_TEXT.encode()}
        for path in sorted((work / PROTO_PACKAGE).iterdir()):
            if not path.name.endswith(GENERATED_SUFFIXES):
                raise SystemExit(f"unexpected protoc output {path.name}")
            text = _IMPORT.sub(f"from {PY_PACKAGE} import ", path.read_text(encoding="utf-8"))
            # the module name protoc gives the message classes (their __module__)
            text = _MODULE_NAME.sub(rf"'{PY_PACKAGE}.\1'", text)
            if _LEFT_OVER.search(text):
                raise SystemExit(f"{path.name}: an import of pgg.v1 was left unrewritten")
            files[path.name] = _mark_generated(text).encode()
    return files


def _generated(out_dir: Path) -> set[str]:
    return {p.name for p in out_dir.glob("*") if p.name.endswith(GENERATED_SUFFIXES)}


def write(out_dir: Path) -> list[str]:
    """Write the stubs to ``out_dir``, removing stale generated files; names written."""
    files = render()
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in _generated(out_dir) - files.keys():
        (out_dir / stale).unlink()
    for name, data in files.items():
        (out_dir / name).write_bytes(data)
    return sorted(files)


def stale(out_dir: Path) -> list[str]:
    """Names of the files in ``out_dir`` that differ from a fresh generation."""
    files = render()
    diff = [name for name, data in files.items()
            if not (out_dir / name).is_file() or (out_dir / name).read_bytes() != data]
    return sorted(diff + sorted(_generated(out_dir) - files.keys()))


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT_DIR, help=f"default: {OUT_DIR}")
    parser.add_argument("--check", action="store_true",
                        help="only compare; exit 1 if any stub differs from a fresh generation")
    args = parser.parse_args(argv)
    if args.check:
        diff = stale(args.out)
        if diff:
            print(f"stale gRPC stubs in {args.out}: {', '.join(diff)}; "
                  "run scripts/gen_protos.py", file=sys.stderr)
            return 1
        print(f"gRPC stubs in {args.out} are current")
        return 0
    for name in write(args.out):
        print(args.out / name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
