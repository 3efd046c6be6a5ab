"""``pgg serve`` (embedded mode) as a process, and ``pgg replay`` against it."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.sim.walk import WalkConfig, walk_windows
from services.common.procs import ROOT, Child, free_port, start_python


@pytest.fixture(scope="module")
def served() -> Iterator[Child]:
    port = free_port()
    proc = start_python("pgg-serve", ["-m", "pgg.cli", "serve", "--port", str(port),
                                      "--grpc-port", "0"], port, ready_path="/readyz")
    yield proc
    proc.stop()


def _replay(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pgg.cli", "replay", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


def test_replay_walk_prints_descriptions_and_speeds(served: Child) -> None:
    out = _replay("--url", served.url, "--walk", "3")
    assert out.returncode == 0, out.stderr
    assert "[demo-walk-7/0000] A person, Person_01, walks" in out.stdout
    assert "Person_01:" in out.stdout and "RTS-smoothed" in out.stdout
    assert "3/3 windows grounded" in out.stderr


def test_replay_jsonl_directory_reports_failures(served: Child, tmp_path: Path) -> None:
    windows, _ = walk_windows(load_map(BUNDLED_MAP), WalkConfig(seed=11, n_windows=2))
    lines = [w.model_dump_json() for w in windows]
    bad = json.loads(lines[0])
    bad["frames"][0]["pose"]["lat_deg"] = 123.0
    bad["window_id"] = "bad"
    (tmp_path / "windows.jsonl").write_text("\n".join([*lines, json.dumps(bad)]) + "\n")
    out = _replay("--url", served.url, "--json", str(tmp_path))
    assert out.returncode == 1
    results = [json.loads(line) for line in out.stdout.splitlines()]
    assert [r.get("window_id") for r in results[:2]] == [w.window_id for w in windows]
    assert "speeds" in results[2]
    assert "window bad: 422 invalid input: frames[0].pose.lat_deg" in out.stderr


def test_replay_warns_of_windows_off_the_map(served: Child, tmp_path: Path) -> None:
    windows, _ = walk_windows(load_map(BUNDLED_MAP), WalkConfig(seed=12, n_windows=2))
    far = json.loads(windows[1].model_dump_json())
    for frame in far["frames"]:
        frame["pose"]["lat_deg"] += 0.3  # 33 km north of the bundled map
    lines = [windows[0].model_dump_json(), json.dumps(far)]
    (tmp_path / "windows.jsonl").write_text("\n".join(lines) + "\n")
    out = _replay("--url", served.url, "--no-finalize", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "pgg replay: 1 window(s) were driven off the gateway's map" in out.stderr
    quiet = _replay("--url", served.url, "--no-finalize", "--walk", "1")
    assert "off the gateway's map" not in quiet.stderr


def test_replay_without_gateway_fails_cleanly() -> None:
    out = _replay("--url", f"http://127.0.0.1:{free_port()}", "--walk", "1")
    assert out.returncode == 2 and "pgg: error: gateway at" in out.stderr
