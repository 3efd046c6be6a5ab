"""The perception stage on configured models: tiny exported ONNX nets (random weights, the
real signatures) stand in for Grounding DINO, SAM, a stereo net and OSNet, and the stage
takes its detections, depth and embeddings from them instead of the weight-free defaults."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from tiny_models import export_detector, export_reid, export_sam, export_stereo

from pgg.perception.depth import box_depth, disparity_to_depth, mask_depth
from pgg.perception.models import AdapterOptions, DetectorConfig, ModelSet
from pgg.perception.stage import perceive_window
from pgg.schemas import LABELS, Window, parse_window

VOCAB = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", ".", "building", "path", "person", "car",
         "square", "people"]
W, H, FX, B = 96, 64, 80.0, 0.2


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> ModelSet:
    torch.manual_seed(0)
    d = tmp_path_factory.mktemp("models")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_detector(d / "grounding_dino.onnx")
        export_sam(d / "sam_encoder.onnx", d / "sam_decoder.onnx")
        export_stereo(d / "stereo.onnx")
        export_reid(d / "osnet.onnx", dim=16)
    (d / "vocab.txt").write_text("\n".join(VOCAB) + "\n", encoding="utf-8")
    # Random weights score near chance: keep every query so the wiring is exercised.
    options = AdapterOptions(detector=DetectorConfig(short_side=64, long_side_max=96,
                                                     box_threshold=0.0, text_threshold=0.0))
    return ModelSet.load(d, options=options)


def _png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    left = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    return left, np.roll(left, -4, axis=1)


def _window(left: np.ndarray, right: np.ndarray, detections: list[dict[str, object]]) -> Window:
    return parse_window({
        "robot_id": "r", "recording_id": "rec", "window_id": "rec/0", "seq": 0,
        "t_start_s": 0.0, "t_end_s": 1.0,
        "camera": {"width_px": W, "height_px": H, "fx_px": FX, "fy_px": FX, "cx_px": W / 2,
                   "cy_px": H / 2, "stereo_baseline_m": B},
        "frames": [{"t_s": 0.0, "pose": {"lat_deg": 47.14, "lon_deg": 9.52},
                    "images": {"left": {"data": _png(left)}, "right": {"data": _png(right)}},
                    "detections": detections}],
        "description": "People cross a square."})


def test_the_zero_shot_detector_and_the_reid_net_are_used(
        models: ModelSet, pair: tuple[np.ndarray, np.ndarray]) -> None:
    out = perceive_window(_window(*pair, []), models=models)
    dets = out.frames[0].detections
    assert dets, "every query passes the zero thresholds"
    assert {d.label for d in dets} <= set(LABELS)
    persons = [d for d in dets if d.label == "person"]
    for det in persons:  # the re-ID net's 16-d embedding, not the 72-d colour histogram
        assert det.embedding is not None and len(det.embedding) == 16


def test_depth_comes_from_the_stereo_net_over_the_sam_mask(
        models: ModelSet, pair: tuple[np.ndarray, np.ndarray]) -> None:
    left, right = pair
    boxes = [[10.0, 10.0, 40.0, 50.0], [50.0, 5.0, 90.0, 60.0]]
    dets = [{"label": "person", "bbox_xyxy_px": b} for b in boxes]
    out = perceive_window(_window(left, right, dets), models=models)
    assert models.stereo is not None and models.segmenter is not None
    rgb_l, rgb_r = (cv2.cvtColor(i, cv2.COLOR_BGR2RGB) for i in (left, right))
    dmap = disparity_to_depth(models.stereo.disparity(rgb_l, rgb_r), FX, B)
    masked = mask_depth(dmap, models.segmenter.masks(rgb_l, np.array(boxes)))
    want = np.where(np.isfinite(masked), masked, box_depth(dmap, np.array(boxes)))
    got = np.array([np.nan if d.depth_m is None else d.depth_m for d in out.frames[0].detections])
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert all(d.depth_sigma_m is None for d in out.frames[0].detections)  # stereo z^2 model
    masks = models.segmenter.masks(rgb_l, np.array(boxes))
    for det, mask in zip(out.frames[0].detections, masks, strict=True):
        ys, xs = np.nonzero(mask)  # the projected pixel is the mask's centroid
        assert det.point_px == pytest.approx((xs.mean(), ys.mean()))


def test_a_model_dir_missing_a_configured_model_fails_naming_the_file(tmp_path: Path) -> None:
    from pgg.errors import PggError
    with pytest.raises(PggError) as err:
        ModelSet.load(tmp_path, names=["reid"])
    assert "osnet.onnx" in str(err.value)
