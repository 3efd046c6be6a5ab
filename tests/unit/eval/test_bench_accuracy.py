"""bench/accuracy.py's verdicts: a cell without reference objects (no building ever in
view) is "n/a", never PASS, and says what it rests on; a map the simulator cannot use
ends the run with its message, not a broken process pool."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from pgg.eval.scenario import RecordingScore, WindowSets, summarize_scores

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_accuracy", REPO / "bench" / "accuracy.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sets(predicted: list[set[str]], reference: list[set[str]]) -> WindowSets:
    """Window sets whose every comparison predicts ``predicted`` against ``reference``."""
    return WindowSets(predicted=predicted, predicted_detected=predicted, online=predicted,
                      detected=predicted, detected_true=reference, visible=reference)


def _no_buildings_table(path_hit: bool) -> dict[str, Any]:
    """Four windows: never a building in view or predicted; one path in view in each,
    matched in all of them (``path_hit``) or in none."""
    paths = [{"way/3"}] * 4
    score = RecordingScore(
        sets={"building": _sets([set()] * 4, [set()] * 4),
              "path": _sets(paths if path_hit else [set()] * 4, paths)},
        speed_errors_kmh=[], speed_sample_errors_kmh=[], car_counts=[(0, 0)] * 4)
    return summarize_scores([score], n_resamples=50)


def test_no_reference_object_is_na_not_pass(bench: ModuleType) -> None:
    table = _no_buildings_table(path_hit=True)
    assert table["buildings"]["osm_vs_gt"]["f1"].value == 1.0  # two empty sets, by design
    per_map = {"hills.osm": {"paper": table, "default": table}}
    pooled = {"paper": table, "default": table}
    got = bench.targets(per_map, pooled)
    assert {k: v for k, v in got.items() if ".buildings." in k} == {
        "hills.osm.buildings.osm_vs_detection_f1>=0.97": None,
        "hills.osm.buildings.half_the_paper_errors": None,
        "hills.osm.buildings.osm_vs_gt_f1>=0.9": None}
    assert got["hills.osm.paths.osm_vs_gt_f1>=0.85"] is True
    assert got["speed_rmse_kmh<=1"] is None  # no person track to score
    text = bench.report(pooled, per_map, bench.calibration(table), got, ("paper", "default"))
    assert "hills.osm.buildings.osm_vs_gt_f1>=0.9 n/a" in text
    assert "hills.osm.paths.osm_vs_gt_f1>=0.85 PASS" in text
    assert not re.search(r"buildings\.\S+ (PASS|FAIL)", text)
    buildings_row = next(line for line in text.splitlines() if line.startswith("| Buildings"))
    assert "1.00" not in buildings_row and buildings_row.count("n/a") == 6
    rows = [[c.strip() for c in line.strip("| ").split("|")] for line in text.splitlines()
            if line.startswith("| hills.osm ")]
    assert ["hills.osm", "4", "0 w, 0 obj", "0 w, 0 obj", "4 w, 1 obj", "4 w, 1 obj"] in rows
    assert ["hills.osm", "paper", "n/a", "n/a", "n/a", "1.000", "1.000", "1.000"] in rows
    assert next(r for r in bench.calibration(table)
                if r["cell"] == "buildings.osm_vs_gt.f1")["within"] is None


def test_a_missed_path_still_fails(bench: ModuleType) -> None:
    table = _no_buildings_table(path_hit=False)
    got = bench.targets({"m": {"paper": table, "default": table}},
                        {"paper": table, "default": table})
    assert got["m.paths.osm_vs_gt_f1>=0.85"] is False


def test_the_json_cells_keep_their_shape_and_add_their_basis(bench: ModuleType) -> None:
    cell = bench._jsonable(_no_buildings_table(path_hit=True))["buildings"]["osm_vs_gt"]
    assert {"f1", "f1_ci", "subset_accuracy", "subset_accuracy_ci"} <= set(cell)
    assert (cell["n_windows"], cell["n_reference_windows"], cell["n_reference_objects"]) == (
        4, 0, 0)
    assert "basis" not in bench._jsonable(_no_buildings_table(path_hit=True))
    json.dumps(cell)


NO_WALKABLE_WAYS = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6">
  <node id="1" lat="47.1400" lon="9.5200"/>
  <node id="2" lat="47.1400" lon="9.5203"/>
  <node id="3" lat="47.1402" lon="9.5203"/>
  <node id="4" lat="47.1402" lon="9.5200"/>
  <node id="5" lat="47.1398" lon="9.5195"/>
  <node id="6" lat="47.1398" lon="9.5210"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/><nd ref="1"/>
    <tag k="building" v="yes"/></way>
  <way id="11"><nd ref="5"/><nd ref="6"/><tag k="highway" v="motorway"/></way>
</osm>
"""


def test_a_map_the_simulator_cannot_use_ends_with_its_message(tmp_path: Path) -> None:
    """The worker's InvalidInput crosses the process pool (it pickles) and is printed."""
    osm = tmp_path / "no_paths.osm"
    osm.write_text(NO_WALKABLE_WAYS)
    run = subprocess.run([sys.executable, str(REPO / "bench" / "accuracy.py"), "--map",
                          str(osm), "--seeds", "1", "--minutes", "0.1", "--no-ablation",
                          "--workers", "1", "--json"], capture_output=True, text=True,
                         timeout=300, cwd=REPO)
    assert run.returncode == 2, run.stderr
    assert "BrokenProcessPool" not in run.stderr and "Traceback" not in run.stderr
    assert f"{osm} seed 1: map: has no walkable ways" in run.stderr
