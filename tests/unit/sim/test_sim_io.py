"""Recording files, the ``pgg simulate`` command and configuration overrides."""

from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path
from typing import Any

import pytest

from pgg.demo import SAMPLE
from pgg.errors import InvalidInput, NotFound
from pgg.osm import BUNDLED_MAP, OsmMap, load_map
from pgg.schemas import parse_window
from pgg.sim import ScenarioConfig, config_from_json, read_recording, simulate, write_recording
from pgg.sim.cli import add_simulate_command


def test_write_read_round_trip(vaduz: OsmMap, tmp_path: Path) -> None:
    rec = simulate(vaduz, ScenarioConfig(), seed=2, minutes=0.2, recording_id="rt")
    write_recording(rec, tmp_path)
    back = read_recording(tmp_path)
    assert back.windows == rec.windows and back.truth == rec.truth
    for line in (tmp_path / "windows.jsonl").read_text().splitlines():
        parse_window(json.loads(line))
    raw = (tmp_path / "windows.jsonl").read_bytes()
    (tmp_path / "windows.jsonl").unlink()
    (tmp_path / "windows.jsonl.gz").write_bytes(gzip.compress(raw))
    assert read_recording(tmp_path).windows == rec.windows


def test_read_errors(tmp_path: Path) -> None:
    with pytest.raises(NotFound):
        read_recording(tmp_path)
    (tmp_path / "windows.jsonl").write_text('{"robot_id": "r"}\n')
    (tmp_path / "truth.jsonl").write_text("{}\n")
    with pytest.raises(InvalidInput) as exc:
        read_recording(tmp_path)
    assert exc.value.field.startswith("windows.jsonl:1.")


def test_simulate_command(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_simulate_command(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["simulate", "--map", str(BUNDLED_MAP), "--seed", "4",
                              "--minutes", "0.1", "-o", str(tmp_path),
                              "--config-json", '{"fp_per_frame": 0.0, "robot_id": "r2"}'])
    assert args.func(args) == 0
    rec = read_recording(tmp_path)
    assert len(rec.windows) == 2 and rec.windows[0].robot_id == "r2"


@pytest.mark.parametrize(("text", "field"), [
    ("{", "config"), ("[1]", "config"), ('{"nope": 1}', "config"),
    ('{"gnss_bias_sigma_m": -1}', "config.gnss_bias_sigma_m"),
    ('{"miss_base": 2}', "config.miss_base"),
    ('{"person_speed_kmh": 5}', "config.person_speed_kmh"),
    ('{"robot_id": 3}', "config.robot_id"),
])
def test_bad_config(text: str, field: str) -> None:
    with pytest.raises(InvalidInput) as exc:
        config_from_json(text)
    assert exc.value.field == field


def test_config_overrides() -> None:
    cfg = config_from_json('{"gnss_bias_sigma_m": 2, "person_speed_kmh": [4, 5]}')
    assert cfg.gnss_bias_sigma_m == 2.0 and cfg.person_speed_kmh == (4, 5)
    assert ScenarioConfig.noiseless().fp_per_frame == 0.0
    assert ScenarioConfig().focal_px == pytest.approx(2448 / 2 / 0.7002075, rel=1e-6)


def _without_depths(window: dict[str, Any]) -> tuple[dict[str, Any], list[float]]:
    """A window's JSON object with its detections' depths taken out, and the depths."""
    depths = [d.pop("depth_m") for f in window["frames"] for d in f["detections"]]
    return window, depths


def test_the_bundled_sample_is_what_its_readme_command_simulates(tmp_path: Path) -> None:
    """pgg/data/sample_recording/README.md says how the sample was made; the simulator
    must still make it (else: regenerate it with that command).

    Line for line, but for a few facade depths: numpy's transcendental functions
    differ in the last bit between its AVX-512 and AVX2 code paths, and where a ray
    meets two facades at one pixel that bit picks the other, so the depth a box
    reports may differ by metres on another CPU (measured: 6 of 23,755 detections,
    on an AVX-512 machine, with the sample made on an AVX2 one). A simulator change
    moves far more than that."""
    assert "--seed 7 --minutes 2" in (SAMPLE / "README.md").read_text(encoding="utf-8")
    rec = simulate(load_map(BUNDLED_MAP), seed=7, minutes=2.0, recording_id="vaduz-sample")
    out = write_recording(rec, tmp_path / "sample")
    n_depths = n_moved = 0
    for name in ("windows.jsonl", "truth.jsonl"):
        with gzip.open(SAMPLE / f"{name}.gz", "rt", encoding="utf-8") as fh:
            bundled = fh.read().splitlines()
        made = (out / name).read_text(encoding="utf-8").splitlines()
        assert len(made) == len(bundled) == 40
        for k, (a, b) in enumerate(zip(made, bundled, strict=True)):
            if a == b or name != "windows.jsonl":
                assert a == b, f"{name} line {k + 1} differs: regenerate the sample"
                n_depths += a.count('"depth_m"')
                continue
            (wa, da), (wb, db) = _without_depths(json.loads(a)), _without_depths(json.loads(b))
            assert wa == wb, f"{name} line {k + 1} differs: regenerate the sample"
            n_depths += len(da)
            moved = [(x, y) for x, y in zip(da, db, strict=True) if x != y]
            n_moved += len(moved)
            assert all(x is not None and y is not None and abs(x - y) <= 0.1 * y
                       for x, y in moved), (k, moved)
    assert n_depths > 20_000
    assert n_moved <= n_depths // 1000, f"{n_moved} depths differ: regenerate the sample"
