"""The simulator's windows: wire format, framing, determinism, motion, noise, truth."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pgg.errors import InvalidInput
from pgg.osm import OsmMap, load_map
from pgg.schemas import parse_window
from pgg.sim import TRUTH_KEYS, Recording, ScenarioConfig, simulate

DATA = Path(__file__).resolve().parents[2] / "data" / "osm"


def _dump(rec: Recording) -> str:
    return "\n".join(w.model_dump_json() for w in rec.windows) + json.dumps(rec.truth)


def test_same_seed_same_recording(vaduz: OsmMap) -> None:
    a = simulate(vaduz, ScenarioConfig(), seed=11, minutes=0.25)
    b = simulate(vaduz, ScenarioConfig(), seed=11, minutes=0.25)
    c = simulate(vaduz, ScenarioConfig(), seed=12, minutes=0.25)
    assert _dump(a) == _dump(b)
    assert _dump(a) != _dump(c)


def test_windows_parse_after_json_round_trip(noisy: Recording) -> None:
    for w, seq in zip(noisy.windows, range(len(noisy.windows)), strict=True):
        parsed = parse_window(json.loads(w.model_dump_json()))
        assert parsed == w
        assert parsed.window_id == f"sim-3/{seq:04d}" and parsed.seq == seq
        assert parsed.robot_id == "sim-wheelchair" and parsed.recording_id == "sim-3"
        assert parsed.description


def test_framing_is_20_hz_in_3_s_windows(noisy: Recording) -> None:
    assert len(noisy.windows) == 20
    for w, window in enumerate(noisy.windows):
        t = np.array([f.t_s for f in window.frames])
        assert len(t) == 60
        np.testing.assert_allclose(np.diff(t), 0.05, atol=1.5e-3)
        assert window.t_start_s == pytest.approx(3.0 * w)
        assert window.t_end_s == pytest.approx(3.0 * w + 3.0)
        assert t[0] == pytest.approx(window.t_start_s) and t[-1] < window.t_end_s


def test_robot_moves_at_wheelchair_pace(noisy: Recording) -> None:
    xy = np.concatenate([np.array(t["robot_enu"]) for t in noisy.truth])
    step = np.hypot(*np.diff(xy, axis=0).T) / 0.05
    assert 1.0 <= float(np.median(step)) <= 1.5
    assert np.mean((step > 0.9) & (step < 1.55)) > 0.95  # corners cut the chord a little


def test_gnss_error_is_metre_scale_and_slow(noisy: Recording, vaduz: OsmMap) -> None:
    poses = [f.pose for w in noisy.windows for f in w.frames]
    enu = vaduz.frame.from_geodetic([p.lat_deg for p in poses], [p.lon_deg for p in poses],
                                    [p.alt_m for p in poses])[:, :2]
    true = np.concatenate([np.array(t["robot_enu"]) for t in noisy.truth])
    err = enu - true
    assert 0.1 < float(np.std(err)) < 3.0
    # a wandering bias: errors 1 s apart are strongly correlated
    lag = 20
    corr = np.corrcoef(err[:-lag, 0], err[lag:, 0])[0, 1]
    assert corr > 0.6


def test_truth_records_match_windows(noisy: Recording) -> None:
    for window, truth in zip(noisy.windows, noisy.truth, strict=True):
        assert tuple(truth) == TRUTH_KEYS
        assert truth["window_id"] == window.window_id
        ids = {d.track_id for f in window.frames for d in f.detections}
        assert set(truth["detections"]) == ids
        assert truth["path_under_robot"] in truth["paths_visible"]
        for tid, rec in truth["detections"].items():
            if rec["object"] is None:
                assert rec["osm_id"] is None
            elif rec["label"] in ("building", "path"):
                assert rec["osm_id"] == rec["object"]
            else:
                assert rec["osm_id"] is None and rec["object"].startswith(rec["label"])
            if rec["label"] == "building" and rec["osm_id"]:
                assert rec["osm_id"] in truth["buildings_visible"], tid


def test_labels_false_positives_and_track_persistence(noisy: Recording) -> None:
    labels = {d.label for w in noisy.windows for f in w.frames for d in f.detections}
    assert labels == {"building", "path", "person", "car"}
    real = fp = 0
    objects_by_id: dict[str, set[str]] = {}
    for truth in noisy.truth:
        for tid, rec in truth["detections"].items():
            if rec["object"] is None:
                fp += 1
            else:
                real += 1
                objects_by_id.setdefault(tid, set()).add(rec["object"])
    assert 0 < fp < real
    assert all(len(objs) == 1 for objs in objects_by_id.values())
    spans = [sum(tid in t["detections"] for t in noisy.truth) for tid in objects_by_id]
    assert max(spans) >= 5  # a building or a path is tracked across windows


def test_person_speeds_are_walking_or_stopped(vaduz: OsmMap) -> None:
    rec = simulate(vaduz, ScenarioConfig(person_stop_fraction=1.0, person_spacing_m=30.0,
                                         person_stop_interval_s=5.0),
                   seed=4, minutes=1.0)
    speeds = np.array([s for t in rec.truth for p in t["persons"].values()
                       for s in p["speed_kmh"]])
    assert len(speeds) > 50
    walking = speeds[speeds > 0]
    assert np.all((walking >= 3.0) & (walking <= 6.0))
    assert np.any(speeds == 0.0) and len(walking) > 0
    for window, truth in zip(rec.windows, rec.truth, strict=True):
        for tid, p in truth["persons"].items():
            frames = [f.t_s for f in window.frames if any(d.track_id == tid
                                                          for d in f.detections)]
            assert p["t_s"] == frames
            assert p["person"] == truth["detections"][tid]["object"]


def test_description_knows_no_osm_names(noisy: Recording, vaduz: OsmMap) -> None:
    names = {n for n in vaduz.buildings.names + vaduz.paths.names if n and len(n) > 3}
    for window in noisy.windows:
        assert window.description is not None
        assert not any(n in window.description for n in names)
        assert window.description.endswith(".")


def test_depth_noise_grows_with_z_squared(vaduz: OsmMap) -> None:
    base = ScenarioConfig.noiseless()
    sigma_disp = 0.5
    a = simulate(vaduz, base, seed=8, minutes=2.0)
    b = simulate(vaduz, ScenarioConfig.noiseless(sigma_disp_px=sigma_disp,
                                                 path_sigma_disp_px=sigma_disp),
                 seed=8, minutes=2.0)
    z, dz = [], []
    for wa, wb in zip(a.windows, b.windows, strict=True):
        for fa, fb in zip(wa.frames, wb.frames, strict=True):
            for da, db in zip(fa.detections, fb.detections, strict=True):
                assert da.track_id == db.track_id
                assert da.depth_m is not None and db.depth_m is not None
                z.append(da.depth_m)
                dz.append(db.depth_m - da.depth_m)
    z_arr, dz_arr = np.array(z), np.array(dz)
    f_b = wa.camera.fx_px * 0.46
    centres, stds = [], []
    for lo, hi in ((8, 15), (15, 30), (30, 60), (60, 120)):
        sel = (z_arr >= lo) & (z_arr < hi)
        assert sel.sum() > 200
        centres.append(math.sqrt(float(np.mean(z_arr[sel] ** 2))))
        stds.append(float(np.std(dz_arr[sel])))
    slope = np.polyfit(np.log(centres), np.log(stds), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.2)
    ratio = np.array(stds) / (np.array(centres) ** 2 * sigma_disp / f_b)
    np.testing.assert_allclose(ratio, 1.0, atol=0.15)


@pytest.mark.parametrize("name", ["krems_centre.osm.gz", "andorra_la_vella.osm.pbf"])
def test_other_extracts(name: str) -> None:
    rec = simulate(load_map(DATA / name), ScenarioConfig(), seed=1, minutes=0.5)
    assert len(rec.windows) == 10
    for window in rec.windows:
        parse_window(json.loads(window.model_dump_json()))
    assert sum(len(t["buildings_visible"]) for t in rec.truth) > 0
    assert all(t["path_under_robot"] for t in rec.truth)
    labels = {d.label for w in rec.windows for f in w.frames for d in f.detections}
    assert {"building", "path"} <= labels


@pytest.mark.parametrize("minutes", [0.0, -1.0, math.nan, math.inf])
def test_bad_minutes(vaduz: OsmMap, minutes: float) -> None:
    with pytest.raises(InvalidInput) as exc:
        simulate(vaduz, ScenarioConfig(), seed=0, minutes=minutes)
    assert exc.value.field == "minutes"


def test_map_without_buildings_or_walkable_ways(vaduz: OsmMap) -> None:
    no_buildings = OsmMap.from_features(vaduz.frame, vaduz.buildings.subset(
        np.zeros(len(vaduz.buildings), dtype=bool)), vaduz.paths)
    with pytest.raises(InvalidInput) as exc:
        simulate(no_buildings, ScenarioConfig(), seed=0, minutes=0.1)
    assert exc.value.field == "map" and "buildings" in exc.value.reason
    roads = np.array([u in ("primary", "secondary") for u in vaduz.paths.usage])
    no_walk = OsmMap.from_features(vaduz.frame, vaduz.buildings, vaduz.paths.subset(roads))
    with pytest.raises(InvalidInput) as exc:
        simulate(no_walk, ScenarioConfig(), seed=0, minutes=0.1)
    assert exc.value.field == "map" and "walkable" in exc.value.reason
    # the message names the ways the map has and the setting that walks them
    assert "its ways are highway ['primary', 'secondary']" in exc.value.reason
    assert "walkable_usages" in exc.value.reason
    streets = simulate(no_walk, ScenarioConfig(walkable_usages=("primary", "secondary")),
                       seed=0, minutes=0.1)
    assert streets.windows
