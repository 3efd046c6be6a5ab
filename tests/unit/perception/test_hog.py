"""HOG people detector on real frames of OpenCV's vtest.avi (tests/data/video/vtest).

The people below were labelled by hand on frame 20 (a 2x zoom of the frame, pixel
grid drawn; boxes around the visible body, head to feet):

* A: man in a dark jacket and jeans, standing left of the sign  (375, 181, 404, 261)
* B: man in a black coat walking towards the camera            (509, 214, 540, 297)
* C: person in a light-blue jacket and white hat, right          (690, 207, 720, 302)

They are 80-95 px tall, just under the 96 px the 64x128 window is trained on,
so at full resolution HOG finds them but after the default 640 px downscale
it mostly does not; the tests pin both behaviours.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from pgg.errors import InvalidInput
from pgg.perception.hog import (
    HogConfig,
    HogPeopleDetector,
    as_boxes,
    box_iou,
    margin_to_score,
    nms,
)

VTEST = Path(__file__).resolve().parents[2] / "data" / "video" / "vtest"
HAND_LABELS_F20 = {"A": (375.0, 181.0, 404.0, 261.0), "B": (509.0, 214.0, 540.0, 297.0),
                   "C": (690.0, 207.0, 720.0, 302.0)}
LAWN_TOP_PX = 330.0  # below this row of every frame: lawn, a tripod, litter; no person


def frame(k: int) -> npt.NDArray[np.uint8]:
    image = cv2.imread(str(VTEST / f"frame_{k:04d}.jpg"), cv2.IMREAD_COLOR)
    assert image is not None, f"missing test frame {k}"
    return np.asarray(image, dtype=np.uint8)


@pytest.fixture(scope="module")
def full_res() -> HogPeopleDetector:
    return HogPeopleDetector(HogConfig(max_width_px=None))


@pytest.fixture(scope="module")
def all_full(full_res: HogPeopleDetector) -> list[tuple[npt.NDArray[np.float64],
                                                        npt.NDArray[np.float64]]]:
    return [full_res.detect(frame(k)) for k in range(40)]


def test_clip_is_forty_native_frames() -> None:
    names = sorted(p.name for p in VTEST.glob("frame_*.jpg"))
    assert names == [f"frame_{k:04d}.jpg" for k in range(40)]
    assert frame(0).shape == (576, 768, 3)


@pytest.mark.parametrize("who", sorted(HAND_LABELS_F20))
def test_full_resolution_finds_hand_labelled_people(full_res: HogPeopleDetector,
                                                    who: str) -> None:
    boxes, _ = full_res.detect(frame(20))
    best = box_iou(np.array(HAND_LABELS_F20[who]), boxes).max()
    assert best >= 0.4, f"{who}: best IoU {best:.2f}"


def test_boxes_are_person_shaped_inside_the_image_and_sorted(
        all_full: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]) -> None:
    boxes = np.concatenate([b for b, _ in all_full])
    assert len(boxes) >= 60  # 97 found when pinned; ~3 people are >= 96 px tall a frame
    aspect = (boxes[:, 3] - boxes[:, 1]) / (boxes[:, 2] - boxes[:, 0])
    assert np.all((aspect > 2.0) & (aspect < 4.0))
    assert np.all((boxes[:, [0, 1]] >= 0.0) & (boxes[:, 2:3] <= 768.0)
                  & (boxes[:, 3:4] <= 576.0))
    for _, scores in all_full:
        assert np.all((scores >= 0.0) & (scores <= 1.0))
        assert np.all(np.diff(scores) <= 0.0)


def test_no_person_found_on_the_empty_lawn(
        all_full: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]) -> None:
    centres_v = np.concatenate([(b[:, 1] + b[:, 3]) / 2.0 for b, _ in all_full])
    assert np.all(centres_v < LAWN_TOP_PX)


def test_default_downscale_finds_fewer_but_some_people(
        all_full: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]) -> None:
    default = HogPeopleDetector()  # max_width_px=640: the 768 px frames shrink to 0.83
    counts = [len(default.detect(frame(k))[0]) for k in range(40)]
    assert sum(counts) >= 25  # 44 when pinned
    assert sum(counts) < sum(len(b) for b, _ in all_full)


def test_downscaled_boxes_map_back_to_input_pixels(full_res: HogPeopleDetector) -> None:
    # A 2x upscale detected at max width 768 sees (nearly) the original frame.
    image = frame(20)
    big = np.asarray(cv2.resize(image, (1536, 1152), interpolation=cv2.INTER_CUBIC), np.uint8)
    boxes_big, _ = HogPeopleDetector(HogConfig(max_width_px=768)).detect(big)
    boxes, _ = full_res.detect(image)
    assert len(boxes_big) == len(boxes) >= 3
    for box in boxes_big / 2.0:
        assert box_iou(box, boxes).max() > 0.8


def test_trim_margin_shrinks_the_window_by_the_dalal_triggs_margin() -> None:
    image = frame(20)
    raw, s_raw = HogPeopleDetector(HogConfig(max_width_px=None, trim_margin=False)).detect(image)
    trimmed, s_trim = HogPeopleDetector(HogConfig(max_width_px=None)).detect(image)
    np.testing.assert_allclose(s_raw, s_trim)
    # 64x128 window, 16 px margin per side: person box 32x96 = half the width, 3/4 the height.
    np.testing.assert_allclose(trimmed[:, 2] - trimmed[:, 0], 0.5 * (raw[:, 2] - raw[:, 0]))
    np.testing.assert_allclose(trimmed[:, 3] - trimmed[:, 1], 0.75 * (raw[:, 3] - raw[:, 1]))
    np.testing.assert_allclose((trimmed[:, 0] + trimmed[:, 2]) / 2, (raw[:, 0] + raw[:, 2]) / 2)


def test_grey_input_is_accepted(full_res: HogPeopleDetector) -> None:
    grey = cv2.cvtColor(frame(20), cv2.COLOR_BGR2GRAY)
    boxes, _ = full_res.detect(grey)
    boxes1, _ = full_res.detect(grey[:, :, None])
    assert len(boxes) >= 2
    np.testing.assert_array_equal(boxes, boxes1)


@pytest.mark.parametrize("image", [np.zeros((576, 768, 3), np.uint8),
                                   np.full((480, 640), 128, np.uint8),
                                   np.zeros((100, 50, 3), np.uint8)],  # smaller than a window
                         ids=["black", "flat_grey", "tiny"])
def test_empty_images_give_no_detection(image: npt.NDArray[np.uint8]) -> None:
    boxes, scores = HogPeopleDetector().detect(image)
    assert boxes.shape == (0, 4) and scores.shape == (0,)
    assert boxes.dtype == np.float64 and scores.dtype == np.float64


@pytest.mark.parametrize(("image", "words"), [
    (np.zeros((576, 768, 3), np.float32), "uint8"),
    (np.zeros((576, 768, 4), np.uint8), "shape"),
    (np.zeros((576, 768, 2), np.uint8), "shape"),
    (np.zeros(100, np.uint8), "shape"),
    (np.zeros((0, 768, 3), np.uint8), "empty"),
])
def test_bad_images_name_the_field(image: npt.NDArray[np.generic], words: str) -> None:
    with pytest.raises(InvalidInput) as err:
        HogPeopleDetector().detect(image, field="frames[2].images.left")
    assert err.value.field == "frames[2].images.left"
    assert words in err.value.reason


def test_margin_to_score_is_the_documented_logistic() -> None:
    # 1 / (1 + e^-2) = 0.880797 for margin 1 at temperature 0.5 (hand / calculator).
    np.testing.assert_allclose(margin_to_score([0.0, 1.0, -1.0], 0.5),
                               [0.5, 0.8807970779778823, 0.11920292202211755])
    assert np.all(np.diff(margin_to_score(np.linspace(-5.0, 5.0, 101))) > 0.0)
    s = margin_to_score(np.linspace(-1e3, 1e3, 101))  # no overflow at extreme margins
    assert np.all(np.diff(s) >= 0.0) and s.min() >= 0.0 and s.max() <= 1.0


def test_nms_hand_example() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 20.0]])
    scores = np.array([0.8, 0.9, 0.5, 0.7])
    # IoU(0, 1) = 81 / 119 = 0.68 -> 0 suppressed by 1; IoU(1, 3) = 81 / 219 = 0.37 -> kept.
    np.testing.assert_array_equal(nms(boxes, scores, 0.5), [1, 3, 2])
    np.testing.assert_array_equal(nms(boxes, scores, 0.7), [1, 0, 3, 2])


def test_min_score_filters() -> None:
    strict = HogPeopleDetector(HogConfig(max_width_px=None, min_score=0.9))
    _, scores = strict.detect(frame(20))
    assert np.all(scores >= 0.9)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"scale": 1.0}, "scale"), ({"max_width_px": 10}, "max_width_px"),
    ({"nms_iou": 0.0}, "nms_iou"), ({"min_score": 1.5}, "min_score"),
    ({"win_stride": (0, 8)}, "win_stride"), ({"score_temperature": 0.0}, "score_temperature"),
    ({"group_threshold": -1}, "group_threshold"),
])
def test_config_checks(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(InvalidInput) as err:
        HogConfig(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == name


@pytest.mark.parametrize(("boxes", "words"), [
    ([[0, 0, 1]], "shape"), ([[0, 0, np.nan, 1]], "NaN"), ([[5, 0, 1, 1]], "x1 > x0"),
])
def test_as_boxes_checks(boxes: list[list[float]], words: str) -> None:
    with pytest.raises(InvalidInput, match=words):
        as_boxes(boxes)
