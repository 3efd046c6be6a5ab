"""The calibration levers of the scenario: path masks, mask spill, correlated misses, clutter."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import numpy.typing as npt
import shapely

from pgg.osm import OsmMap, id_to_key
from pgg.schemas import Detection, Window
from pgg.sim import Recording, ScenarioConfig, simulate

FloatArray = npt.NDArray[np.float64]


def _path_dets(rec: Recording) -> dict[tuple[str, int, str], tuple[str, tuple[float, ...],
                                                                     float]]:
    """(window id, frame index, osm id) -> (osm id, box, depth) of every path detection."""
    out = {}
    for window, truth in zip(rec.windows, rec.truth, strict=True):
        for f, frame in enumerate(window.frames):
            for d in frame.detections:
                if d.label == "path":
                    osm_id = truth["detections"][str(d.track_id)]["osm_id"]
                    assert d.depth_m is not None
                    out[(window.window_id, f, osm_id)] = (osm_id, d.bbox_xyxy_px, d.depth_m)
    return out


def _seen_paths(osm_map: OsmMap, rec: Recording, every: int = 6) -> Iterator[tuple[
        Window, Detection, shapely.Geometry, FloatArray, float, float]]:
    """Every ``every``-th frame's path detections: ``(window, detection, the way's true
    geometry, the camera's ENU position, cos yaw, sin yaw)``."""
    index = {int(k): i for i, k in enumerate(osm_map.paths.keys)}
    for window, truth in zip(rec.windows, rec.truth, strict=True):
        cam = window.camera
        for frame in window.frames[::every]:
            p = frame.pose
            body = osm_map.frame.from_geodetic([p.lat_deg], [p.lon_deg], [p.alt_m])[0, :2]
            c, s = float(np.cos(p.yaw_rad)), float(np.sin(p.yaw_rad))
            centre = body + cam.body_from_camera.translation_m[0] * np.array([c, s])
            for d in (d for d in frame.detections if d.label == "path"):
                osm_id = truth["detections"][str(d.track_id)]["osm_id"]
                yield window, d, osm_map.paths.geoms[index[id_to_key(osm_id)]], centre, c, s


def test_mask_box_spans_its_way_and_depth_is_on_it(vaduz: OsmMap) -> None:
    rec = simulate(vaduz, ScenarioConfig.noiseless(path_spill_prob=0.0), seed=5, minutes=0.5)
    checked = 0
    for window, d, geom, centre, c, s in _seen_paths(vaduz, rec):
        cam = window.camera
        line = geom.exterior if geom.geom_type == "Polygon" else geom
        pts = shapely.get_coordinates(shapely.segmentize(line, 0.5)) - centre
        fwd = pts @ np.array([c, s])  # optical z of ground points
        right = pts @ np.array([s, -c])  # optical x
        ok = fwd > 0.5
        u = cam.cx_px + cam.fx_px * right[ok] / fwd[ok]
        v = cam.cy_px + cam.fy_px * 1.2 / fwd[ok]  # camera 1.2 m above the ground
        x0, y0, x1, y1 = d.bbox_xyxy_px
        # 1 px, plus what the pose's rounding (~1 cm, 1e-5 rad) moves a near
        # point: an area's outline bounds its box exactly (no width to pad it)
        tol = 1.0 + cam.fx_px * 0.02 / fwd[ok]
        inside = (u >= x0 - tol) & (u <= x1 + tol) & (v >= y0 - tol) & (v <= y1 + tol)
        # the box holds the way's ground; the depth is one of its points' z
        assert inside.any(), window.window_id
        assert fwd[ok][inside].min() - 1.0 <= d.depth_m <= fwd[ok][inside].max() + 1.0
        checked += 1
    assert checked > 50


def test_spill_moves_boxes_not_detections(vaduz: OsmMap) -> None:
    tight = _path_dets(simulate(vaduz, ScenarioConfig.noiseless(path_spill_prob=0.0),
                                seed=6, minutes=1.0))
    leaky = _path_dets(simulate(vaduz, ScenarioConfig.noiseless(path_spill_prob=1.0),
                                seed=6, minutes=1.0))
    assert set(tight) == set(leaky)  # every way is still detected in the same frames
    moved = sum(tight[k][1] != leaky[k][1] for k in tight)
    assert moved > 0.05 * len(tight)  # but touching ways' boxes cover each other


def _never_detected(rec: Recording) -> tuple[int, int]:
    missed = total = 0
    for truth in rec.truth:
        found = {d["osm_id"] for d in truth["detections"].values() if d["label"] == "building"}
        total += len(truth["buildings_visible"])
        missed += len(set(truth["buildings_visible"]) - found)
    return missed, total


def test_correlated_misses_lose_whole_windows(vaduz: OsmMap) -> None:
    base = dict(fp_per_frame=0.0, miss_base=0.3)
    indep = _never_detected(simulate(vaduz, ScenarioConfig(miss_correlation=0.0, **base),
                                     seed=7, minutes=1.0))
    corr = _never_detected(simulate(vaduz, ScenarioConfig(miss_correlation=0.95, **base),
                                    seed=7, minutes=1.0))
    assert corr[1] > 50 and indep[1] > 50
    # independent 30 % misses over dozens of frames almost never lose a building for a
    # whole window; persistent ones do
    assert corr[0] / corr[1] > 3.0 * indep[0] / indep[1] + 0.05


def test_clutter_hides_far_facades(vaduz: OsmMap) -> None:
    open_view = simulate(vaduz, ScenarioConfig.noiseless(clutter_free_path_m=float("inf")),
                         seed=8, minutes=1.0)
    cluttered = simulate(vaduz, ScenarioConfig.noiseless(clutter_free_path_m=20.0),
                         seed=8, minutes=1.0)
    n_open = sum(len(t["buildings_visible"]) for t in open_view.truth)
    n_clut = sum(len(t["buildings_visible"]) for t in cluttered.truth)
    assert n_clut < 0.8 * n_open
    for a, b in zip(open_view.truth, cluttered.truth, strict=True):
        assert set(b["buildings_visible"]) <= set(a["buildings_visible"])


def test_area_mask_box_stays_within_its_polygon(vaduz: OsmMap) -> None:
    """An area way's ground is its polygon: the box spans its outline's pixels (plus
    the pad), never a made-up width beyond it (on the ground: u = cx + f x / z)."""
    rec = simulate(vaduz, ScenarioConfig.noiseless(path_spill_prob=0.0), seed=8, minutes=1.0)
    checked = 0
    for window, d, geom, centre, c, s in _seen_paths(vaduz, rec):
        if geom.geom_type != "Polygon":
            continue
        cam = window.camera
        pts = shapely.get_coordinates(shapely.segmentize(geom.exterior, 0.5)) - centre
        fwd, right = pts @ np.array([c, s]), pts @ np.array([s, -c])
        ok = fwd > 0.5
        u = cam.cx_px + cam.fx_px * right[ok] / fwd[ok]
        x0, _, x1, _ = d.bbox_xyxy_px
        assert x0 >= max(u.min(), 0.0) - 1.0 and x1 <= min(u.max(), cam.width_px) + 1.0
        checked += 1
    assert checked > 10
