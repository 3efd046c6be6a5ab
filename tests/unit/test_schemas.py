"""Wire-model validation: every bad field is named in the error."""

from __future__ import annotations

import copy
import math
from typing import Any

import pytest

from pgg.errors import ERROR_TABLE, Conflict, InvalidInput, NotFound, PggError, mapping_for
from pgg.schemas import Window, parse_window


def _window() -> dict[str, Any]:
    return {
        "robot_id": "wheelchair-01",
        "recording_id": "campus-run-7",
        "window_id": "campus-run-7/0042",
        "seq": 42,
        "t_start_s": 126.0,
        "t_end_s": 129.0,
        "camera": {"width_px": 2448, "height_px": 2048, "fx_px": 2200.0, "fy_px": 2200.0,
                   "cx_px": 1224.0, "cy_px": 1024.0, "stereo_baseline_m": 0.46},
        "frames": [{
            "t_s": 126.05,
            "pose": {"lat_deg": 47.1410, "lon_deg": 9.5209, "alt_m": 455.0, "yaw_rad": 1.57},
            "detections": [{"label": "building", "score": 0.91,
                            "bbox_xyxy_px": [100, 200, 900, 1100], "depth_m": 42.0,
                            "track_id": "b3"}],
        }],
        "description": "A person is walking along a paved path near a building.",
    }


def test_design_example_parses() -> None:
    window = parse_window(_window())
    assert isinstance(window, Window)
    assert window.frames[0].detections[0].depth_m == 42.0
    # The default mounting quaternion of DESIGN.md §5 is kept (already unit norm).
    assert window.camera.body_from_camera.rotation_xyzw == (0.5, -0.5, 0.5, -0.5)


def _set(doc: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    node: Any = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


@pytest.mark.parametrize(
    ("path", "value", "field", "reason"),
    [
        (("frames", 0, "pose", "lat_deg"), 91.0, "frames[0].pose.lat_deg", "less than or equal"),
        (("frames", 0, "pose", "lat_deg"), math.nan, "frames[0].pose.lat_deg", "finite"),
        (("frames", 0, "pose", "lon_deg"), -181.0, "frames[0].pose.lon_deg", "greater than"),
        (("frames", 0, "pose", "yaw_rad"), math.inf, "frames[0].pose.yaw_rad", "finite"),
        (("frames", 0, "detections", 0, "depth_m"), 0.0, "frames[0].detections[0].depth_m",
         "greater than 0"),
        (("frames", 0, "detections", 0, "depth_m"), -3.0, "frames[0].detections[0].depth_m",
         "greater than 0"),
        (("frames", 0, "detections", 0, "depth_m"), math.nan, "frames[0].detections[0].depth_m",
         "finite"),
        (("frames", 0, "detections", 0, "bbox_xyxy_px"), [900, 200, 100, 1100],
         "frames[0].detections[0].bbox_xyxy_px", "inverted"),
        (("frames", 0, "detections", 0, "label"), "sofa", "frames[0].detections[0].label",
         "unknown label 'sofa'"),
        (("frames", 0, "detections", 0, "score"), 1.5, "frames[0].detections[0].score",
         "less than or equal to 1"),
        (("camera", "fx_px"), -1.0, "camera.fx_px", "greater than 0"),
        (("camera", "body_from_camera"), {"rotation_xyzw": [0, 0, 0, 0]},
         "camera.body_from_camera.rotation_xyzw", "unit quaternion"),
        (("frames",), [], "frames", "at least 1"),
        (("t_end_s",), 100.0, "t_end_s", "100.0 precedes t_start_s 126.0"),
        (("frames", 0, "t_s"), 129.5, "frames[0].t_s",
         "129.5 lies outside the window's t_start_s .. t_end_s (126.0 .. 129.0)"),
        (("frames", 0, "t_s"), 125.9, "frames[0].t_s", "lies outside"),
        # a clock in nanoseconds sent as seconds: 20 Hz frames no float64 tells apart
        (("t_start_s",), 1.7e18, "t_start_s", "no clock in seconds"),
        (("t_end_s",), -2e11, "t_end_s", "a clock in ms, us or ns?"),
        (("frames", 0, "t_s"), 1.0e15, "frames[0].t_s", "|t| <= 1e+11"),
    ],
)
def test_bad_field_is_named(path: tuple[Any, ...], value: Any, field: str, reason: str) -> None:
    doc = copy.deepcopy(_window())
    _set(doc, path, value)
    with pytest.raises(InvalidInput) as info:
        parse_window(doc)
    assert info.value.field == field
    assert reason in info.value.reason


def _two_frames(t0: float, t1: float) -> dict[str, Any]:
    doc = _window()
    doc["frames"].append(copy.deepcopy(doc["frames"][0]))
    doc["frames"][0]["t_s"], doc["frames"][1]["t_s"] = t0, t1
    return doc


def test_unix_time_and_boot_time_are_clocks_in_seconds() -> None:
    for t0 in (1.766e9, 0.0, -5.0, 9.9e10):
        window = parse_window(_two_frames(t0, t0 + 0.05) | {"t_start_s": t0, "t_end_s": t0 + 1})
        assert window.frames[1].t_s == t0 + 0.05


def test_frames_out_of_order_name_the_later_frame() -> None:
    with pytest.raises(InvalidInput) as info:
        parse_window(_two_frames(126.5, 126.25))
    assert info.value.field == "frames[1].t_s"
    assert "126.25 precedes frames[0].t_s 126.5" in info.value.reason


@pytest.mark.parametrize(("t0", "t1"), [
    (126.0, 129.0),             # on the bounds
    (126.0 - 0.0009, 129.0009),  # rounded clocks: within FRAME_TIME_SLACK_S
    (127.0, 127.0),             # two frames at one time (a second camera)
])
def test_frame_times_within_the_window_parse(t0: float, t1: float) -> None:
    window = parse_window(_two_frames(t0, t1))
    assert [f.t_s for f in window.frames] == [t0, t1]


def test_unknown_field_rejected() -> None:
    doc = _window()
    doc["frames"][0]["pose"]["heading"] = 3.0
    with pytest.raises(InvalidInput) as info:
        parse_window(doc)
    assert info.value.field == "frames[0].pose.heading"


@pytest.mark.parametrize(
    ("error", "status", "code"),
    [
        (InvalidInput("x", "bad"), 422, "INVALID_ARGUMENT"),
        (NotFound("no such recording"), 404, "NOT_FOUND"),
        (Conflict("stale"), 409, "ABORTED"),
        (PggError("boom"), 500, "INTERNAL"),
    ],
)
def test_error_table(error: PggError, status: int, code: str) -> None:
    mapping = mapping_for(error)
    assert (mapping.http_status, mapping.grpc_code) == (status, code)
    assert set(ERROR_TABLE) >= {InvalidInput, NotFound, Conflict}


def test_invalid_input_message_names_field() -> None:
    err = InvalidInput("frames[1].pose.lat_deg", "must lie in [-90, 90] degrees")
    assert str(err) == "frames[1].pose.lat_deg: must lie in [-90, 90] degrees"
