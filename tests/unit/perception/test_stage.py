"""The perception stage on real images: stereo (Aloe), depth maps, LiDAR, the ground plane,
HOG persons with embeddings (vtest), and the errors that name frame and camera."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from pgg.errors import InvalidInput
from pgg.perception.depth import encode_depth_png
from pgg.perception.hog import HogConfig
from pgg.perception.stage import PerceptionConfig, needs_perception, perceive_window
from pgg.perception.stereo import StereoConfig
from pgg.schemas import Window, parse_window
from pgg.stages import WindowLimits, check_limits

DATA = Path(__file__).resolve().parents[2] / "data"
ALOE = DATA / "stereo" / "aloe"
VTEST = DATA / "video" / "vtest"
FX, BASELINE = 1000.0, 0.16  # any rig: the oracle below uses the same fx B


def _jpeg(image: npt.NDArray[np.uint8]) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


def _window(width: int, height: int, frames: list[dict[str, Any]], *,
            baseline: float | None = BASELINE, description: str | None = "A scene.",
            pitch: float = 0.0, height_m: float = 1.2) -> Window:
    for i, frame in enumerate(frames):
        frame.setdefault("t_s", 0.1 * i)
        frame.setdefault("pose", {"lat_deg": 47.14, "lon_deg": 9.52, "pitch_rad": pitch})
    camera: dict[str, Any] = {"width_px": width, "height_px": height, "fx_px": FX, "fy_px": FX,
                              "cx_px": width / 2, "cy_px": height / 2,
                              "body_from_camera": {"translation_m": [0.0, 0.0, height_m]}}
    if baseline is not None:
        camera["stereo_baseline_m"] = baseline
    return parse_window({"robot_id": "r", "recording_id": "rec", "window_id": "rec/0",
                         "seq": 0, "t_start_s": 0.0, "t_end_s": 3.0, "camera": camera,
                         "frames": frames, "description": description})


def _dets(window: Window, frame: int = 0) -> list[Any]:
    return list(window.frames[frame].detections)


# ------------------------------------------------------------------ stereo on the Aloe pair


def test_stereo_depth_of_boxes_matches_the_ground_truth_disparity() -> None:
    left = cv2.imread(str(ALOE / "aloeL.jpg"))
    right = cv2.imread(str(ALOE / "aloeR.jpg"))
    gt = cv2.imread(str(ALOE / "aloeGT.png"), cv2.IMREAD_UNCHANGED).astype(np.float64)
    h, w = left.shape[:2]
    boxes = [[100.0, 100.0, 200.0, 200.0], [300.0, 150.0, 400.0, 300.0],
             [450.0, 250.0, 560.0, 400.0]]
    frame = {"images": {"left": {"data": _jpeg(left)}, "right": {"data": _jpeg(right)}},
             "detections": [{"label": "bench", "bbox_xyxy_px": b} for b in boxes]}
    cfg = PerceptionConfig(stereo=StereoConfig(num_disparities=224, block_size=5))
    out = perceive_window(_window(w, h, [frame]), cfg)
    for det, box in zip(_dets(out), boxes, strict=True):
        x0, y0, x1, y1 = (int(v) for v in box)
        qw, qh = (x1 - x0) // 4, (y1 - y0) // 4
        core = gt[y0 + qh:y1 - qh + 1, x0 + qw:x1 - qw + 1]
        want = FX * BASELINE / float(np.median(core[core > 0]))
        assert det.depth_m == pytest.approx(want, rel=0.03)
        assert det.depth_sigma_m is None  # the projection applies the stereo z^2 model
    assert out.frames[0].images is None  # a described window drops its images


# ------------------------------------------------------------------ depth maps and LiDAR


def _lidar_wall(z_m: float, half_width_m: float = 3.0) -> bytes:
    """A vertical wall of points z_m ahead of a camera 1.2 m up (body frame)."""
    ys, zs = np.meshgrid(np.linspace(-half_width_m, half_width_m, 61), np.linspace(0.2, 2.2, 21))
    pts = np.column_stack([np.full(ys.size, z_m), ys.ravel(), zs.ravel()])
    return pts.astype("<f4").tobytes()


def test_depth_png_then_lidar_priority() -> None:
    w, h = 640, 480
    depth = np.full((h, w), 20.0)
    frame = {"images": {"depth": {"encoding": "png_uint16_mm", "data": encode_depth_png(depth)}},
             "detections": [{"label": "car", "bbox_xyxy_px": [280.0, 200.0, 360.0, 280.0]}]}
    from_map = _dets(perceive_window(_window(w, h, [frame], baseline=None)))[0]
    assert from_map.depth_m == pytest.approx(20.0)
    assert from_map.depth_sigma_m == pytest.approx(0.02 * 20.0)
    frame["lidar"] = {"points_xyz_f32": _lidar_wall(12.0)}
    from_lidar = _dets(perceive_window(_window(w, h, [frame], baseline=None)))[0]
    assert from_lidar.depth_m == pytest.approx(12.0, abs=0.05)  # LiDAR wins over the map
    assert from_lidar.depth_sigma_m is not None and from_lidar.depth_sigma_m < 0.5


def test_float32_depth_map() -> None:
    w, h = 64, 48
    depth = np.full((h, w), 7.5, "<f4")
    frame = {"images": {"depth": {"encoding": "float32_m", "data": depth.tobytes(),
                                  "width_px": w, "height_px": h}},
             "detections": [{"label": "bench", "bbox_xyxy_px": [10.0, 10.0, 30.0, 30.0]}]}
    assert _dets(perceive_window(_window(w, h, [frame])))[0].depth_m == pytest.approx(7.5)


@pytest.mark.parametrize("value", [3.0e38, 2.0e4, -5.0, float("inf")])
def test_depth_map_values_no_detection_may_carry_are_no_depth(value: float) -> None:
    """A float32 map of 3e38 m (or 20 km) gave a person 3e38 m away: the perception stage
    wrote it with ``model_copy``, past the Detection's ``depth_m <= MAX_DEPTH_M``. Such a
    value is no depth: the next source (here the ground plane) places the box, exactly as
    with a map of NaN."""
    w, h = 1000, 800

    def frame(fill: float) -> dict[str, Any]:
        depth = np.full((h, w), fill, "<f4")
        return {"images": {"depth": {"encoding": "float32_m", "data": depth.tobytes(),
                                     "width_px": w, "height_px": h}},
                "detections": [{"label": "person",
                                "bbox_xyxy_px": [480.0, 300.0, 520.0, 500.0]},
                               {"label": "building", "bbox_xyxy_px": [0.0, 0.0, 300.0, 300.0]}]}

    got = _dets(perceive_window(_window(w, h, [frame(value)], baseline=None)))
    want = _dets(perceive_window(_window(w, h, [frame(float("nan"))], baseline=None)))
    assert got == want
    assert got[0].depth_m == pytest.approx(12.0, rel=1e-6)  # the ground plane's
    assert got[1].depth_m is None  # a building has no ground contact: no depth at all


def test_lidar_returns_beyond_the_depth_bound_are_no_depth() -> None:
    """A wall of LiDAR points 50 km ahead is no depth a detection may carry."""
    w, h = 640, 480
    frame = {"lidar": {"points_xyz_f32": _lidar_wall(5.0e4, half_width_m=4000.0)},
             "detections": [{"label": "building", "bbox_xyxy_px": [280.0, 200.0, 360.0, 280.0]}]}
    got = _dets(perceive_window(_window(w, h, [frame], baseline=None)))[0]
    assert got.depth_m is None


# ------------------------------------------------------------------ the ground plane


def test_ground_plane_places_boxes_without_any_depth() -> None:
    """Level camera 1.2 m up, f = 1000: a foot row 100 px below the centre is 12 m away;
    a path box is placed by its centre row (the ground itself)."""
    w, h = 1000, 800
    dets = [{"label": "person", "bbox_xyxy_px": [480.0, 300.0, 520.0, 500.0]},
            {"label": "path", "bbox_xyxy_px": [300.0, 460.0, 700.0, 540.0]},
            {"label": "building", "bbox_xyxy_px": [0.0, 0.0, 300.0, 300.0]}]
    window = _window(w, h, [{"detections": dets}], baseline=None)
    assert needs_perception(window)
    got = _dets(perceive_window(window))
    assert got[0].depth_m == pytest.approx(12.0, rel=1e-6)
    assert got[1].depth_m == pytest.approx(12.0, rel=1e-6)
    assert got[0].point_px == (500.0, 500.0)  # the foot pixel is what gets projected
    assert got[1].point_px == (500.0, 500.0)
    assert got[0].depth_sigma_m is not None and got[0].depth_sigma_m > 0.0
    assert got[2].depth_m is None  # a building does not stand on a point of the ground


def test_a_ground_contact_the_distortion_cannot_invert_names_the_detection() -> None:
    """Was a 422 at ``pixels``, a field of no request."""
    dets = [{"label": "bench", "bbox_xyxy_px": [10.0, 10.0, 50.0, 60.0], "depth_m": 4.0},
            {"label": "building", "bbox_xyxy_px": [0.0, 0.0, 300.0, 300.0]},
            {"label": "person", "bbox_xyxy_px": [10.0, 10.0, 50.0, 1.0e8]}]
    window = _window(1000, 800, [{"detections": []}, {"detections": dets}], baseline=None)
    camera = window.camera.model_copy(update={"distortion": (-0.3, 0.1, 0.0, 0.0, 0.0)})
    window = window.model_copy(update={"camera": camera})
    with pytest.raises(InvalidInput) as err:
        perceive_window(window)
    assert err.value.field == "frames[1].detections[2].bbox_xyxy_px"
    assert "camera.distortion" in err.value.reason


def test_a_box_far_outside_the_image_is_left_to_grounding() -> None:
    """Edges near 1.8e308 px: their sum overflowed to an infinite contact pixel (a 422 at
    ``pixels``); such a box lies outside the image, which grounding refuses naming it."""
    dets = [{"label": "person", "bbox_xyxy_px": [1.0e307, 1.0e307, 1.7e308, 1.7e308]},
            {"label": "person", "bbox_xyxy_px": [480.0, 300.0, 520.0, 500.0]}]
    got = _dets(perceive_window(_window(1000, 800, [{"detections": dets}], baseline=None)))
    assert got[0].depth_m is None
    assert got[1].depth_m == pytest.approx(12.0, rel=1e-6)


def test_windows_with_depth_and_no_images_pass_through() -> None:
    dets = [{"label": "person", "bbox_xyxy_px": [480.0, 300.0, 520.0, 500.0], "depth_m": 9.0}]
    window = _window(1000, 800, [{"detections": dets}])
    assert not needs_perception(window)
    assert perceive_window(window) is window


# ------------------------------------------------------------------ HOG persons on vtest


@pytest.fixture(scope="module")
def vtest_frame() -> npt.NDArray[np.uint8]:
    image = cv2.imread(str(VTEST / "frame_0010.jpg"))
    assert image is not None
    return image


def test_hog_finds_persons_with_embeddings_and_ground_depth(
        vtest_frame: npt.NDArray[np.uint8]) -> None:
    h, w = vtest_frame.shape[:2]
    frame = {"images": {"left": {"data": _jpeg(vtest_frame)}}}
    window = _window(w, h, [frame], baseline=None, description=None, pitch=math.radians(30),
                     height_m=6.0)
    # vtest's people are 80-95 px tall, under the 96 px HOG needs: upscale by 1.5.
    native = _dets(perceive_window(window))
    out = perceive_window(window, PerceptionConfig(hog=HogConfig(max_width_px=None,
                                                                 upscale=1.5)))
    persons = _dets(out)
    assert len(persons) >= 4 and len(persons) > len(native)
    assert {d.label for d in persons} == {"person"}
    for det in persons:
        assert det.embedding is not None and math.isclose(
            float(np.linalg.norm(det.embedding)), 1.0, rel_tol=1e-4)
        assert det.depth_m is not None and 3.0 < det.depth_m < 80.0
    assert out.frames[0].images is not None  # no description: the VLM may want them


# ------------------------------------------------------------------ bad images and limits


def test_a_corrupt_image_names_the_frame_and_camera() -> None:
    frames = [{"detections": []}, {"images": {"left": {"data": b"\xff\xd8 not a jpeg"}}}]
    with pytest.raises(InvalidInput) as err:
        perceive_window(_window(64, 48, frames))
    assert err.value.field == "frames[1].images.left"
    assert "decodable" in err.value.reason


def test_an_image_of_the_wrong_size_names_the_camera_size() -> None:
    image = np.zeros((10, 20, 3), np.uint8)
    with pytest.raises(InvalidInput) as err:
        perceive_window(_window(64, 48, [{"images": {"right": {"data": _jpeg(image)}}}]))
    assert err.value.field == "frames[0].images.right" and "20x10" in err.value.reason


def test_a_truncated_float32_depth_map_is_rejected_by_the_schema() -> None:
    with pytest.raises(InvalidInput) as err:
        _window(8, 8, [{"images": {"depth": {"encoding": "float32_m", "data": b"\0" * 12,
                                             "width_px": 8, "height_px": 8}}}])
    assert err.value.field == "frames[0].images.depth"


def test_media_limits_name_the_setting() -> None:
    big = {"images": {"left": {"data": b"x" * 2048}}}
    window = _window(64, 48, [big])
    with pytest.raises(InvalidInput) as err:
        check_limits(window, WindowLimits(max_image_bytes=1024))
    assert err.value.field == "frames[0].images.left"
    assert "PGG_MAX_IMAGE_BYTES=1024" in err.value.reason
    lidar = _window(64, 48, [{"lidar": {"points_xyz_f32": _lidar_wall(5.0)}}])
    with pytest.raises(InvalidInput) as err:
        check_limits(lidar, WindowLimits(max_lidar_points=10))
    assert "PGG_MAX_LIDAR_POINTS=10" in err.value.reason
    with pytest.raises(InvalidInput) as err:
        check_limits(_window(64, 48, [dict(big), dict(big)]), WindowLimits(max_images_per_window=1))
    assert err.value.field == "frames"


def test_images_travel_as_base64_in_json_and_as_bytes_in_python() -> None:
    window = _window(64, 48, [{"images": {"left": {"data": b"\x89PNG raw"}}}])
    assert window.frames[0].images is not None and window.frames[0].images.left is not None
    assert window.frames[0].images.left.data == b"\x89PNG raw"
    text = window.model_dump_json()
    assert '"iVBORyByYXc="' in text  # base64 of the bytes
    assert Window.model_validate_json(text) == window
    with pytest.raises(InvalidInput) as err:
        _window(64, 48, [{"images": {"left": {"data": "not base64!"}}}])
    assert err.value.field == "frames[0].images.left.data"


# ------------------------------------------------------------------ concurrency


def test_image_windows_are_perceived_at_most_workers_at_once(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """On the default executor (min(32, CPUs + 4) threads) eight 2448x2048 stereo windows
    at once held 1.86 GB; the stage's own pool bounds them, and their memory."""
    import asyncio
    import threading
    import time

    from pgg.perception import stage as stage_module
    from pgg.perception.stage import ImagePerception

    lock = threading.Lock()
    running, peak = 0, 0

    def slow(window: Window, *args: object) -> Window:
        nonlocal running, peak
        with lock:
            running += 1
            peak = max(peak, running)
        time.sleep(0.05)
        with lock:
            running -= 1
        return window

    monkeypatch.setattr(stage_module, "perceive_window", slow)
    stage = ImagePerception(PerceptionConfig(workers=2))
    window = _window(64, 48, [{"images": {"left": {"data": b"\x89PNG"}}}])

    async def main() -> list[Window]:
        try:
            return list(await asyncio.gather(*(stage.perceive(window) for _ in range(8))))
        finally:
            await stage.close()

    assert len(asyncio.run(main())) == 8
    assert peak == 2
    with pytest.raises(ValueError, match="workers"):
        PerceptionConfig(workers=0)
