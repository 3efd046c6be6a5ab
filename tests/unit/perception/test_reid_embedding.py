"""Colour-histogram re-ID embeddings: hand-computed histograms, synthetic figures, real frames."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from pgg.errors import InvalidInput
from pgg.perception.reid import ColourConfig, colour_embedding, degenerate_embedding

VTEST = Path(__file__).resolve().parents[2] / "data" / "video" / "vtest"
ONE_STRIPE = ColourConfig(stripes=1, inner_width=1.0)  # D = 16 hue + 8 grey


def _figure(shirt_bgr: tuple[int, int, int], trousers_bgr: tuple[int, int, int],
            gain: float = 1.0, seed: int = 0) -> npt.NDArray[np.uint8]:
    """A 200x120 scene: grey-green background, a 40x150 figure with a skin-toned head."""
    rng = np.random.default_rng(seed)
    img = np.empty((200, 120, 3))
    img[:] = (90, 120, 100)
    img[25:50, 50:70] = (140, 170, 220)  # head
    img[50:110, 40:80] = shirt_bgr
    img[110:175, 42:78] = trousers_bgr
    img = img * gain + rng.normal(0.0, 4.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


FIGURE_BOX = [[38.0, 25.0, 82.0, 175.0]]


def _cos(a: npt.NDArray[np.float32], b: npt.NDArray[np.float32]) -> float:
    return float(np.dot(a.ravel(), b.ravel()))


def test_pure_red_patch_by_hand() -> None:
    # BGR (0, 0, 255): H = 0 deg, S = V = 1. Hue bin i is centred at (i + 0.5) * 22.5 deg,
    # so H = 0 lies halfway between bins 15 and 0: 0.5 each, nothing grey.
    img = np.zeros((10, 10, 3), np.uint8)
    img[:, :, 2] = 255
    emb = colour_embedding(img, [[0, 0, 10, 10]], ONE_STRIPE)[0]
    want = np.zeros(24)
    want[0] = want[15] = 1.0 / math.sqrt(2.0)
    np.testing.assert_allclose(emb, want, atol=1e-6)


def test_mid_grey_patch_by_hand() -> None:
    # (128, 128, 128): S = 0 (no hue vote); V = 128/255, grey position 7 V = 3.51373,
    # so bins 3 and 4 get 0.48627 and 0.51373 (then the vector is L2-normalized).
    img = np.full((10, 10, 3), 128, np.uint8)
    emb = colour_embedding(img, [[0, 0, 10, 10]], ONE_STRIPE)[0]
    w4 = 7 * 128 / 255 - 3
    want = np.zeros(24)
    want[16 + 3], want[16 + 4] = 1 - w4, w4
    np.testing.assert_allclose(emb, want / np.linalg.norm(want), atol=1e-6)
    assert np.all(emb[:16] == 0.0)


def test_near_black_noise_does_not_vote_hue() -> None:
    # V <= 12/255 < dark_value 0.2: JPEG-noise colours in a black jacket.
    rng = np.random.default_rng(1)
    img = rng.integers(0, 13, (40, 20, 3)).astype(np.uint8)
    emb = colour_embedding(img, [[0, 0, 20, 40]], ONE_STRIPE)[0]
    hue_mass, grey_mass = emb[:16].sum(), emb[16:].sum()
    assert hue_mass < 0.25 * grey_mass


def test_shape_dtype_norm() -> None:
    img = _figure((40, 40, 200), (160, 60, 30))
    boxes = [[38, 25, 82, 175], [0, 0, 30, 60], [100, 150, 150, 260]]  # last one clipped
    emb = colour_embedding(img, boxes)
    assert emb.shape == (3, ColourConfig().dim) == (3, 72)
    assert emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, rtol=1e-6)
    assert np.all(emb >= 0.0)
    assert colour_embedding(img, np.zeros((0, 4))).shape == (0, 72)


def test_same_figure_under_brightness_change_is_similar_other_figure_is_not() -> None:
    red_blue = _figure((40, 40, 200), (160, 60, 30))
    red_blue_dim = _figure((40, 40, 200), (160, 60, 30), gain=0.7, seed=1)
    red_blue_bright = _figure((40, 40, 200), (160, 60, 30), gain=1.2, seed=2)
    green_black = _figure((50, 170, 40), (25, 25, 25), seed=3)
    e = {name: colour_embedding(img, FIGURE_BOX) for name, img in [
        ("ref", red_blue), ("dim", red_blue_dim), ("bright", red_blue_bright),
        ("other", green_black)]}
    # The hue part is exposure-invariant; the grey part (background, head) is not.
    assert _cos(e["ref"], e["dim"]) > 0.85  # 0.896 when pinned
    assert _cos(e["ref"], e["bright"]) > 0.85  # 0.909
    assert _cos(e["ref"], e["other"]) < 0.3


def test_stripes_tell_swapped_colours_apart() -> None:
    # Same colours, swapped between shirt and trousers: a whole-box histogram could
    # not separate them; the stripes do.
    a = colour_embedding(_figure((40, 40, 200), (160, 60, 30)), FIGURE_BOX)
    b = colour_embedding(_figure((160, 60, 30), (40, 40, 200), seed=5), FIGURE_BOX)
    assert _cos(a, b) < 0.6


def test_degenerate_boxes_get_the_uniform_vector() -> None:
    img = _figure((40, 40, 200), (160, 60, 30))
    boxes: list[list[float]] = [[200, 0, 260, 50],  # entirely right of the image
                                [10, 10, 11, 11.4],  # rounds to 1 row, fewer than 3 stripes
                                [38, 25, 82, 175]]
    emb = colour_embedding(img, boxes)
    d = ColourConfig().dim
    np.testing.assert_allclose(emb[0], np.full(d, 1 / math.sqrt(d)), rtol=1e-6)
    np.testing.assert_array_equal(emb[1], degenerate_embedding())
    assert _cos(emb[0], emb[2]) < 0.5


@pytest.mark.parametrize(("image", "boxes", "field"), [
    (np.zeros((50, 50), np.uint8), [[0, 0, 10, 10]], "image"),
    (np.zeros((50, 50, 3), np.float64), [[0, 0, 10, 10]], "image"),
    (np.zeros((50, 50, 3), np.uint8), [[0, 0, 10]], "boxes_xyxy"),
    (np.zeros((50, 50, 3), np.uint8), [[10, 0, 0, 10]], "boxes_xyxy"),
])
def test_bad_input_names_the_field(image: npt.NDArray[np.generic], boxes: list[list[float]],
                                   field: str) -> None:
    with pytest.raises(InvalidInput) as err:
        colour_embedding(image, boxes)
    assert err.value.field == field


def test_config_checks() -> None:
    with pytest.raises(InvalidInput, match="stripes"):
        ColourConfig(stripes=0)
    with pytest.raises(InvalidInput, match="inner_width"):
        ColourConfig(inner_width=0.0)


# Boxes from the full-resolution HOG output on these frames, checked by eye
# (test_hog.py describes A, B and C): A stands, B walks towards the camera, C is
# in a light-blue jacket. A and B both wear dark clothes, the hard case.
REAL = {
    ("A", 16): (370, 171, 403, 271), ("A", 20): (372, 166, 407, 271),
    ("B", 16): (471, 207, 504, 306), ("B", 20): (512, 208, 546, 307),
    ("B", 23): (536, 214, 572, 320),
    ("C", 20): (682, 183, 723, 307), ("C", 23): (655, 193, 692, 303),
}


def test_real_frames_same_person_beats_different_people() -> None:
    emb = {}
    for k in (16, 20, 23):
        image = cv2.imread(str(VTEST / f"frame_{k:04d}.jpg"), cv2.IMREAD_COLOR)
        assert image is not None
        keys = [key for key in REAL if key[1] == k]
        for key, e in zip(keys, colour_embedding(image, [REAL[key] for key in keys]),
                          strict=True):
            emb[key] = e
    same = [_cos(emb[a], emb[b]) for a in emb for b in emb if a < b and a[0] == b[0]]
    cross = [_cos(emb[a], emb[b]) for a in emb for b in emb if a < b and a[0] != b[0]]
    assert len(same) == 5 and len(cross) == 16
    assert min(same) > max(cross) + 0.05, (sorted(same), sorted(cross))
    assert min(same) > 0.85
