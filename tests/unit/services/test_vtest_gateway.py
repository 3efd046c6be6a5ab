"""A camera-only robot through the gateway: vtest.avi frames (a fixed camera over a plaza,
no depth, no detections) come back as tracked, ground-plane-projected persons with
plausible walking speeds.

The tripod is not calibrated, so its camera is a plausible one: 768 x 576 px with
fx = 665 px (~60 deg horizontal field of view), 6 m above the plaza, pitched 30 deg
down. With these, the median HOG person is 1.66 m tall (worked out from the boxes'
bottom and top rows), which is what people are; the test checks that again.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi import FastAPI
from svc_helpers import AppClient

from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings

VTEST = Path(__file__).resolve().parents[2] / "data" / "video" / "vtest"
FPS = 10.0  # the clip's native rate (tests/data/video/README.md)
FX, HEIGHT_M, PITCH = 665.0, 6.0, math.radians(30.0)
Make = Callable[[FastAPI], AppClient]


def _windows(step: int = 2, per_window: int = 10) -> list[dict[str, Any]]:
    paths = sorted(VTEST.glob("frame_*.jpg"))[::step]
    assert len(paths) == 20
    windows = []
    for seq, start in enumerate(range(0, len(paths), per_window)):
        frames = []
        for k, path in enumerate(paths[start:start + per_window]):
            t = (start + k) * step / FPS
            frames.append({
                "t_s": t,
                "pose": {"lat_deg": 47.1395, "lon_deg": 9.5215, "alt_m": 455.0,
                         "pitch_rad": PITCH, "yaw_rad": 0.3, "sigma_pos_m": 0.05,
                         "sigma_yaw_rad": 0.005},
                "images": {"left": {"data": base64.b64encode(path.read_bytes()).decode()}}})
        windows.append({
            "robot_id": "tripod-1", "recording_id": "vtest", "window_id": f"vtest/{seq}",
            "seq": seq, "t_start_s": frames[0]["t_s"], "t_end_s": frames[-1]["t_s"] + step / FPS,
            "camera": {"width_px": 768, "height_px": 576, "fx_px": FX, "fy_px": FX,
                       "cx_px": 384.0, "cy_px": 288.0,
                       "body_from_camera": {"translation_m": [0.0, 0.0, HEIGHT_M]}},
            "frames": frames,
            "description": "People are walking across a paved square."})
    return windows


@pytest.fixture(scope="module")
def results() -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any]]:
    api = AppClient(create_app(GatewaySettings(hog_upscale=1.5, hog_max_width_px=2000)))
    try:
        out = []
        for window in _windows():
            resp = api.post("/v1/windows", json=window)
            assert resp.status_code == 200, resp.text
            out.append(resp.json())
        tracks = api.get("/v1/recordings/tripod-1/vtest/tracks").json()
        final = api.post("/v1/recordings/tripod-1/vtest/finalize").json()
        return out, tracks, final
    finally:
        api.close()


def test_persons_are_tracked_across_windows(
        results: tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any]]) -> None:
    windows, tracks, _ = results
    for result in windows:
        persons = [f for f in result["facts"] if f["kind"] == "person"]
        assert len(persons) >= 2, result["description"]
        assert result["skipped"].get("no_depth", 0) == 0  # the ground plane placed them all
        assert "Person_" in result["description"]
    first = {f["track_id"] for f in windows[0]["facts"] if f["kind"] == "person"}
    second = {f["track_id"] for f in windows[1]["facts"] if f["kind"] == "person"}
    assert first & second, "a person tracked in window 0 goes on in window 1"
    assert tracks["n_persons"] >= 2


def test_ground_plane_positions_and_speeds_are_plausible(
        results: tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any]]) -> None:
    windows, _, final = results
    distances = [f["distance_m"] for w in windows for f in w["facts"]
                 if f["kind"] == "person" and f["distance_m"] is not None]
    assert distances and 5.0 < float(np.median(distances)) < 30.0
    speeds = [f["speed_kmh"] for f in final["speeds"] if f["n_observations"] >= 8]
    assert len(speeds) >= 2
    # People stroll across a plaza: between a slow walk and a brisk one.
    assert 1.5 < float(np.median(speeds)) < 8.0, speeds


def test_the_plausible_camera_makes_people_human_sized() -> None:
    """The camera choice above, checked: HOG boxes of frame 20 are people 1.3-2.1 m tall."""
    from pgg.geo.rotations import rpy_to_matrix
    from pgg.perception.hog import HogConfig, HogPeopleDetector

    image = cv2.imread(str(VTEST / "frame_0020.jpg"))
    boxes, _ = HogPeopleDetector(HogConfig(max_width_px=None, upscale=1.5)).detect(image)
    optical_to_body = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    rot = rpy_to_matrix([0.0], [PITCH], [0.0])[0] @ optical_to_body
    cam = np.array([0.0, 0.0, HEIGHT_M])

    def ray(u: float, v: float) -> Any:
        return rot @ np.array([(u - 384.0) / FX, (v - 288.0) / FX, 1.0])

    heights = []
    for x0, y0, x1, y1 in boxes:
        foot_ray = ray((x0 + x1) / 2, y1)
        foot = cam - HEIGHT_M / foot_ray[2] * foot_ray
        head_ray = ray((x0 + x1) / 2, y0)
        reach = math.hypot(foot[0], foot[1]) / math.hypot(head_ray[0], head_ray[1])
        heights.append(float((cam + reach * head_ray)[2]))
    assert len(heights) >= 3
    assert 1.3 < float(np.median(heights)) < 2.1, heights
