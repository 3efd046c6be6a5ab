"""Clipping extracts (round trip through load_map) and the ``pgg map`` commands."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from pgg.errors import InvalidInput
from pgg.osm import load_map
from pgg.osm.cli import add_map_commands
from pgg.osm.clip import clip_file

DATA = Path(__file__).resolve().parents[2] / "data" / "osm"
SUB_BBOX = (9.520, 47.138, 9.524, 47.141)


@pytest.mark.parametrize(("src", "out_name"), [
    ("vaduz_centre.osm.gz", "sub.osm.gz"),
    ("vaduz_centre.osm.gz", "sub.osm.pbf"),
    ("vaduz_centre.osm.gz", "sub.osm"),
])
def test_clip_round_trip(tmp_path: Path, src: str, out_name: str) -> None:
    full = load_map(DATA / src)
    out = tmp_path / out_name
    counts = clip_file(DATA / src, SUB_BBOX, out)
    assert counts["ways"] > 0
    sub = load_map(out, origin=full.frame)
    expected = full.clip(SUB_BBOX)
    assert set(sub.buildings.keys) == set(expected.buildings.keys)
    assert set(sub.paths.keys) == set(expected.paths.keys)
    # the geometries are complete, not cut at the box
    by_key = dict(zip(full.buildings.keys, full.buildings.geoms, strict=True))
    for key, geom in zip(sub.buildings.keys, sub.buildings.geoms, strict=True):
        assert geom.area == pytest.approx(by_key[key].area, rel=1e-9)
    # nothing skipped but the path-area multipolygons (pedestrian plazas), as in the source
    assert sub.stats["skipped_path_area_relation"] <= full.stats["skipped_path_area_relation"]
    assert all(v == 0 for k, v in sub.stats.items() if k != "skipped_path_area_relation")


@pytest.mark.parametrize("bbox", [
    (9.53, 47.13, 9.52, 47.14), (9.52, 47.14, 9.53, 47.14), (200.0, 47.0, 201.0, 48.0),
    (9.0, -91.0, 9.1, 47.0), (9.0, 47.0, 9.1), (9.0, float("nan"), 9.1, 47.1),
])
def test_clip_rejects_bad_bbox(tmp_path: Path, bbox: tuple[float, ...]) -> None:
    with pytest.raises(InvalidInput) as info:
        clip_file(DATA / "vaduz_centre.osm.gz", bbox, tmp_path / "x.osm")
    assert info.value.field == "bbox"


def test_clip_rejects_unreadable_source(tmp_path: Path) -> None:
    bad = tmp_path / "bad.osm"
    bad.write_text("<osm><node id=", encoding="utf-8")
    with pytest.raises(InvalidInput) as info:
        clip_file(bad, SUB_BBOX, tmp_path / "x.osm")
    assert info.value.field == "map"


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="pgg")
    add_map_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    code: int = args.func(args)
    return code


def test_cli_info_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["map", "info", str(DATA / "vaduz_centre.osm.gz"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    m = load_map(DATA / "vaduz_centre.osm.gz")
    assert summary["buildings"] == len(m.buildings)
    assert summary["named_buildings"] == sum(1 for t in m.buildings.tags if "name" in t)
    assert sum(summary["paths_by_usage"].values()) == len(m.paths)
    assert summary["stats"]["skipped_unclosed"] == 0


def test_cli_info_text_and_clip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["map", "info", str(DATA / "krems_centre.osm.gz")]) == 0
    assert "buildings:" in capsys.readouterr().out
    out = tmp_path / "c.osm.gz"
    bbox = ",".join(str(v) for v in SUB_BBOX)
    assert _run(["map", "clip", str(DATA / "vaduz_centre.osm.gz"), "--bbox", bbox,
                 "-o", str(out)]) == 0
    assert out.is_file() and "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["map", "info", "/nonexistent/map.osm"],
    ["map", "clip", str(DATA / "vaduz_centre.osm.gz"), "--bbox", "1,2,3", "-o", "x.osm"],
])
def test_cli_errors_are_clean(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
