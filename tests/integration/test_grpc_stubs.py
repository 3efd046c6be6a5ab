"""The committed stubs in services/gateway/pb are what scripts/gen_protos.py generates now."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "gen_protos.py"
COMMITTED = ROOT / "services" / "gateway" / "pb"


def _gen(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120, check=False)


def test_committed_stubs_equal_fresh_ones(tmp_path: Path) -> None:
    out = tmp_path / "pb"
    run = _gen("--out", str(out))
    assert run.returncode == 0, run.stderr
    fresh = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
    committed = {p.name: p.read_bytes() for p in sorted(COMMITTED.iterdir()) if p.is_file()}
    assert {"grounding_pb2.py", "grounding_pb2.pyi", "grounding_pb2_grpc.py", "window_pb2.py",
            "result_pb2.py", "__init__.py"} <= set(fresh)
    stale = sorted(n for n in fresh.keys() | committed.keys()
                   if fresh.get(n) != committed.get(n))
    assert not stale, f"stale stubs {stale}: run .venv/bin/python scripts/gen_protos.py"


def test_check_mode_passes_on_the_committed_stubs() -> None:
    run = _gen("--check")
    assert run.returncode == 0, run.stderr


def test_check_mode_fails_on_a_stale_stub(tmp_path: Path) -> None:
    out = tmp_path / "pb"
    assert _gen("--out", str(out)).returncode == 0
    stub = out / "window_pb2.py"
    stub.write_bytes(stub.read_bytes() + b"# edited by hand\n")
    (out / "old_pb2.py").write_text("# a stub whose .proto was removed\n")
    run = _gen("--check", "--out", str(out))
    assert run.returncode == 1
    assert "old_pb2.py" in run.stderr and "window_pb2.py" in run.stderr


def test_stubs_do_not_import_the_proto_package_path() -> None:
    for path in COMMITTED.glob("*_pb2*.py*"):
        text = path.read_text(encoding="utf-8")
        assert "from pgg.v1 import" not in text, path.name
