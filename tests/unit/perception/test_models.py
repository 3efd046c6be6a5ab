"""Model adapters: tokenizer, prompts, pure pre/postprocessing worked by hand, and the whole
path (preprocess -> onnxruntime -> postprocess) on tiny exported nets; ModelSet errors and
``pgg models check``."""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from pgg.cli import main as pgg_main  # noqa: E402
from pgg.errors import InvalidInput, NotFound  # noqa: E402
from pgg.perception import models_cli  # noqa: E402
from pgg.perception.models import (  # noqa: E402
    DETECTOR_CONTRACT,
    REID_CONTRACT,
    DetectedBox,
    Detector,
    DetectorConfig,
    ModelFiles,
    ModelSet,
    ReidConfig,
    ReidNet,
    SamFrame,
    Segmenter,
    SegmenterConfig,
    StereoNetConfig,
    best_mask,
    box_iou,
    build_prompt,
    check_contract,
    detector_postprocess,
    detector_preprocess,
    detector_resize_shape,
    l2_normalize,
    mask_centroid,
    nms,
    reid_crops,
    sam_box_prompt,
    sam_preprocess,
    stereo_postprocess,
    stereo_preprocess,
)
from pgg.perception.runners import (  # noqa: E402
    ModelError,
    OnnxRunner,
    Runner,
    TensorSpec,
    validate_feeds,
)
from pgg.perception.tokenizer import (  # noqa: E402
    WordPieceTokenizer,
    basic_tokens,
    phrase_label,
    prompt_phrases,
)
from pgg.schemas import LABELS  # noqa: E402
from tests.unit.perception.tiny_models import (  # noqa: E402
    TinyStereo,
    export_detector,
    export_reid,
    export_sam,
    export_stereo,
    export_wrong_reid,
)

VOCAB = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", ".", ",", "!", "building", "path", "person", "car",
         "paved", "traffic", "light", "stop", "sign", "un", "##aff", "##able", "hello", "world",
         "cafe", "##s", "bench", "foot", "##way", "lamp", "post", "red", "house"]
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406])
IMAGENET_STD = np.array([0.229, 0.224, 0.225])


def logit(p: float) -> float:
    """Inverse sigmoid."""
    return math.log(p / (1.0 - p))


@pytest.fixture(scope="module")
def tok() -> WordPieceTokenizer:
    """The hand-made vocabulary above."""
    return WordPieceTokenizer({t: i for i, t in enumerate(VOCAB)})


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """All four tiny models under their default names, plus variants, and vocab.txt."""
    d = tmp_path_factory.mktemp("models")
    export_detector(d / "grounding_dino.onnx")
    export_detector(d / "gd_token_types.onnx", token_types=True)
    export_sam(d / "sam_encoder.onnx", d / "sam_decoder.onnx")
    export_stereo(d / "stereo.onnx")
    export_stereo(d / "stereo_rank3.onnx", rank3=True)
    export_reid(d / "osnet.onnx")
    export_reid(d / "osnet_b4.onnx", batch=4)
    export_reid(d / "osnet_small.onnx", crop_hw=(128, 64))
    export_wrong_reid(d / "osnet_wrong.onnx")
    with warnings.catch_warnings():  # torch.jit.script announces its deprecation
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(TinyStereo().eval()).save(str(d / "stereo.ts"))
    (d / "vocab.txt").write_text("\n".join(VOCAB) + "\n", encoding="utf-8")
    return d


@pytest.fixture(scope="module")
def models(model_dir: Path) -> ModelSet:
    """All four adapters loaded from ``model_dir``."""
    return ModelSet.load(model_dir)


class Canned:
    """A runner returning fixed outputs; it checks and records its feeds."""

    def __init__(self, inputs: list[TensorSpec], outputs: dict[str, np.ndarray]) -> None:
        self.inputs = inputs
        self.outputs = [TensorSpec(k, v.shape, v.dtype) for k, v in outputs.items()]
        self.providers = ["canned"]
        self.result = outputs
        self.feeds: list[Mapping[str, np.ndarray]] = []

    def run(self, feeds: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Check ``feeds`` against the specs, remember them, return the canned outputs."""
        validate_feeds(self.inputs, feeds)
        self.feeds.append(feeds)
        return self.result


class Recording:
    """Wraps a runner and records every feed."""

    def __init__(self, inner: Runner) -> None:
        self.inner = inner
        self.inputs, self.outputs, self.providers = inner.inputs, inner.outputs, inner.providers
        self.feeds: list[Mapping[str, np.ndarray]] = []

    def run(self, feeds: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Record and forward."""
        self.feeds.append(feeds)
        return self.inner.run(feeds)


# --- tokenizer and prompts ----------------------------------------------------------

def test_basic_tokens_lowercase_strip_accents_split_punctuation() -> None:
    assert basic_tokens("Hello, WORLD!  Café\tpark-like 中文") == [
        "hello", ",", "world", "!", "cafe", "park", "-", "like", "中", "文"]


@pytest.mark.parametrize(("text", "tokens"), [
    ("unaffable", ["un", "##aff", "##able"]),        # BERT's own docstring example
    ("buildings cars", ["building", "##s", "car", "##s"]),
    ("footway", ["foot", "##way"]),
    ("unx", ["[UNK]"]),                                # "un" matches, "##x" does not
    ("Hello, world!", ["hello", ",", "world", "!"]),
    ("a" * 101, ["[UNK]"]),
])
def test_wordpiece(tok: WordPieceTokenizer, text: str, tokens: list[str]) -> None:
    assert tok.tokenize(text) == tokens


def test_vocab_file(tmp_path: Path) -> None:
    path = tmp_path / "vocab.txt"
    path.write_text("\n".join(VOCAB), encoding="utf-8")
    tok = WordPieceTokenizer.from_file(path)
    assert tok.ids(["[CLS]", "car", "zzz", "[SEP]"]) == [2, 10, 1, 3]
    with pytest.raises(NotFound, match=r"nope\.txt: vocabulary file not found"):
        WordPieceTokenizer.from_file(tmp_path / "nope.txt")
    path.write_text("car\n[UNK]\n", encoding="utf-8")
    with pytest.raises(ModelError, match=r"vocab.txt: vocabulary lacks \[CLS\], \[SEP\]"):
        WordPieceTokenizer.from_file(path)


def test_build_prompt_spans(tok: WordPieceTokenizer) -> None:
    prompt = build_prompt(tok, ["car", "Traffic  Light", "car", "", "footway"])
    # [CLS] car . traffic light . foot ##way . [SEP]
    assert prompt.input_ids.tolist() == [2, 10, 4, 12, 13, 4, 24, 25, 4, 3]
    assert prompt.phrases == ("car", "traffic light", "footway")
    assert prompt.spans == ((1, 2), (3, 5), (6, 8))
    # the same ids as tokenizing the joined caption Grounding DINO is trained on
    caption = tok.ids(tok.tokenize(" . ".join(prompt.phrases) + " ."))
    assert prompt.input_ids.tolist() == [tok.cls_id, *caption, tok.sep_id]


def test_build_prompt_token_budget(tok: WordPieceTokenizer) -> None:
    # [CLS] car . = 3, traffic light . would reach 6 + [SEP] = 7 > 6
    assert build_prompt(tok, ["car", "traffic light"], max_tokens=6).phrases == ("car",)
    with pytest.raises(InvalidInput, match="phrases"):
        build_prompt(tok, ["", "  "])


@pytest.mark.parametrize(("phrase", "label"), [
    ("paved path", "path"), ("red house", "building"), ("women", "person"),
    ("Pedestrians", "person"), ("sidewalk", "path"), ("buses", "bus"),
    ("traffic lights", "traffic light"), ("stop sign", "stop sign"), ("parked cars", "car"),
    ("bikes", "bicycle"), ("vehicle", "car"), ("trees", "tree"), ("lamp post", None), ("", None),
])
def test_phrase_label(phrase: str, label: str | None) -> None:
    assert phrase_label(phrase) == label
    assert label is None or label in LABELS


@pytest.mark.parametrize(("description", "extra"), [
    ("A person is walking along a paved path in a park-like setting, with cars parked on "
     "either side.", ["paved path"]),
    ("Two women cross the street near a red house, and a dog sits on a bench.",
     ["red house", "dog", "bench"]),
    ("A man walking dogs slowly passes parked cars and a traffic light.",
     ["dogs", "parked cars", "traffic light"]),
    (None, []),
])
def test_prompt_phrases(description: str | None, extra: list[str]) -> None:
    assert prompt_phrases(description) == ["building", "path", "person", "car", *extra]


def test_prompt_phrases_custom_defaults_and_cap() -> None:
    got = prompt_phrases("a bench, a dog and a tree", defaults=["Bench", "bench"], max_phrases=2)
    assert got == ["bench", "dog"]


# --- detector -----------------------------------------------------------------------

@pytest.mark.parametrize(("hw", "expected"), [
    ((480, 640), (800, 1066)),    # short side 800, long 1066 <= 1333
    ((800, 600), (1066, 800)),
    ((800, 1000), (800, 1000)),   # already there
    ((1000, 4000), (333, 1332)),  # long side capped: short = round(1333 * 1000 / 4000) = 333
    ((100, 200), (666, 1332)),    # round(666.5) = 666, Python's half-to-even, as in HF
])
def test_detector_resize_shape(hw: tuple[int, int], expected: tuple[int, int]) -> None:
    assert detector_resize_shape(*hw) == expected


def test_detector_preprocess_normalizes_imagenet() -> None:
    image = np.empty((30, 40, 3), np.uint8)
    image[:] = (124, 116, 104)
    x = detector_preprocess(image, DetectorConfig(short_side=60, long_side_max=100))
    assert x.shape == (1, 3, 60, 80) and x.dtype == np.float32
    expected = (np.array([124, 116, 104]) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    np.testing.assert_allclose(x[0, :, 10, 10], expected, rtol=1e-5)
    assert detector_preprocess(image, DetectorConfig(), fixed_hw=(32, 48)).shape == (1, 3, 32, 48)


def test_box_iou_and_nms_by_hand() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 10]], float)
    np.testing.assert_allclose(box_iou(boxes[:1], boxes[1:2]), [[81 / 119]])
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    # box 1 overlaps box 0 (IoU 0.68) in the same group; box 3 equals box 0 but another group
    kept = nms(boxes, scores, np.array([0, 0, 0, 1]), 0.5)
    assert kept.tolist() == [0, 2, 3]
    # one group, looser threshold: box 1 (0.68) survives, box 3 (1.0) does not
    assert nms(boxes, scores, np.zeros(4, np.int64), 0.7).tolist() == [0, 1, 2]
    assert nms(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), 0.5).tolist() == []


def _hand_logits(tok: WordPieceTokenizer, pad_to: int | None = None
                 ) -> tuple[np.ndarray, np.ndarray, Any]:
    """A prompt "car . person . traffic light ." (T = 9) and 7 queries worked by hand."""
    prompt = build_prompt(tok, ["car", "person", "traffic light"])
    assert prompt.spans == ((1, 2), (3, 4), (5, 7))
    probs = np.full((7, 9), 0.01)
    probs[:, 0] = 0.99                                   # [CLS]: names no class, ignored
    probs[0, 1] = 0.9                                    # q0 car 0.9
    probs[2, 3], probs[2, 1] = 0.6, 0.3                  # q2 person 0.6
    probs[3, 1] = 0.8                                    # q3 car 0.8, overlaps q0 -> NMS
    probs[4, 1] = 0.7                                    # q4 car 0.7 on q2's box
    probs[5, 5], probs[5, 6], probs[5, 3] = 0.85, 0.1, 0.45  # q5 traffic light, mean 0.475
    probs[6, 5], probs[6, 6] = 0.4, 0.05                 # q6 mean 0.225 < text_threshold
    logits = np.vectorize(logit)(probs)                  # q1: nothing above 0.01
    if pad_to:  # HF pads the text axis to 256 with -inf
        logits = np.concatenate([logits, np.full((7, pad_to - 9), -np.inf)], axis=1)
    boxes = np.array([[0.5, 0.5, 0.2, 0.4], [0.5, 0.5, 0.2, 0.4], [0.25, 0.5, 0.1, 0.2],
                      [0.51, 0.5, 0.2, 0.4], [0.25, 0.5, 0.1, 0.2], [0.95, 0.1, 0.2, 0.4],
                      [0.3, 0.3, 0.1, 0.1]])
    return logits.astype(np.float32), boxes.astype(np.float32), prompt


EXPECTED_HAND = [  # image 100 x 200 (H x W); x = cx * 200, y = cy * 100
    ("car", "car", 0.9, (80.0, 30.0, 120.0, 70.0)),
    ("traffic light", "traffic light", 0.85, (170.0, 0.0, 200.0, 30.0)),  # clipped
    ("car", "car", 0.7, (40.0, 40.0, 60.0, 60.0)),   # same box as the person: other class
    ("person", "person", 0.6, (40.0, 40.0, 60.0, 60.0)),
]


@pytest.mark.parametrize("pad_to", [None, 256])
def test_detector_postprocess_by_hand(tok: WordPieceTokenizer, pad_to: int | None) -> None:
    logits, boxes, prompt = _hand_logits(tok, pad_to)
    got = detector_postprocess(logits, boxes, prompt, (100, 200), DetectorConfig())
    assert [(d.label, d.phrase) for d in got] == [(e[0], e[1]) for e in EXPECTED_HAND]
    np.testing.assert_allclose([d.score for d in got], [e[2] for e in EXPECTED_HAND], rtol=1e-5)
    np.testing.assert_allclose([d.bbox_xyxy for d in got], [e[3] for e in EXPECTED_HAND],
                               atol=1e-3)


def test_detector_postprocess_unmapped_phrase_and_bad_shapes(tok: WordPieceTokenizer) -> None:
    prompt = build_prompt(tok, ["lamp post"])               # [CLS] lamp post . [SEP]
    logits = np.full((2, 5), logit(0.01), np.float32)
    logits[0, 1:3] = logit(0.8)
    boxes = np.array([[0.5, 0.5, 0.5, 0.5], [0.5, 0.5, 0.5, 0.5]], np.float32)
    got = detector_postprocess(logits, boxes, prompt, (10, 10), DetectorConfig())
    assert got == [DetectedBox(None, "lamp post", pytest.approx(0.8), (2.5, 2.5, 7.5, 7.5))]
    with pytest.raises(ModelError, match="prompt of 5 tokens"):
        detector_postprocess(logits[:, :4], boxes, prompt, (10, 10), DetectorConfig())


def test_detector_wiring_with_canned_outputs(tok: WordPieceTokenizer) -> None:
    logits, boxes, prompt = _hand_logits(tok, pad_to=256)
    runner = Canned([t.spec() for t in DETECTOR_CONTRACT.inputs],
                    {"logits": logits[None], "pred_boxes": boxes[None]})
    got = Detector(runner, tok).detect(np.zeros((100, 200, 3), np.uint8),
                                       ["car", "person", "traffic light"])
    np.testing.assert_allclose([d.bbox_xyxy for d in got], [e[3] for e in EXPECTED_HAND],
                               atol=1e-3)
    feeds = runner.feeds[0]
    assert feeds["pixel_values"].shape == (1, 3, 666, 1332)  # 1600 > 1333: long side capped
    np.testing.assert_array_equal(feeds["input_ids"][0], prompt.input_ids)
    np.testing.assert_array_equal(feeds["token_type_ids"], 0)
    np.testing.assert_array_equal(feeds["attention_mask"], 1)


@pytest.mark.parametrize("file", ["grounding_dino.onnx", "gd_token_types.onnx"])
def test_detector_end_to_end_onnx(model_dir: Path, tok: WordPieceTokenizer, file: str) -> None:
    runner = Recording(OnnxRunner(model_dir / file))
    detector = Detector(runner, tok, DetectorConfig(box_threshold=0.0, text_threshold=0.0))
    image = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    got = detector.detect(image, ["building", "path", "person", "car", "lamp post"])
    assert runner.feeds[0]["pixel_values"].shape == (1, 3, 800, 1066)
    assert 1 <= len(got) <= 5  # Q = 5 queries
    for det in got:
        assert det.label in (*LABELS, None) and det.phrase in ("building", "path", "person",
                                                               "car", "lamp post")
        x0, y0, x1, y1 = det.bbox_xyxy
        assert 0 <= x0 < x1 <= 64 and 0 <= y0 < y1 <= 48 and 0 <= det.score <= 1
    with pytest.raises(InvalidInput, match="image_rgb"):
        detector.detect(np.zeros((48, 64), np.uint8), ["car"])


# --- segmenter ----------------------------------------------------------------------

def test_sam_preprocess_resizes_normalizes_pads() -> None:
    image = np.full((48, 64, 3), 200, np.uint8)
    frame = sam_preprocess(image)
    assert frame.image.shape == (1, 3, 1024, 1024)
    assert frame.orig_hw == (48, 64) and frame.resized_hw == (768, 1024)
    expected = (200 - np.array([123.675, 116.28, 103.53])) / np.array([58.395, 57.12, 57.375])
    np.testing.assert_allclose(frame.image[0, :, 767, 1023], expected, rtol=1e-5)
    assert not frame.image[0, :, 768:, :].any()               # zero padding below
    assert sam_preprocess(np.zeros((100, 30, 3), np.uint8)).resized_hw == (1024, 307)  # 307.2


@pytest.mark.parametrize("pad", [False, True])
def test_sam_box_prompt(pad: bool) -> None:
    frame = SamFrame(np.zeros(1, np.float32), (48, 64), (768, 1024))  # x16 on both axes
    coords, labels = sam_box_prompt(np.array([[8.0, 4.0, 40.0, 30.0]]), frame, pad)
    want_c = [[128, 64], [640, 480]] + ([[0, 0]] if pad else [])
    want_l = [2, 3] + ([-1] if pad else [])
    np.testing.assert_allclose(coords, [want_c])
    np.testing.assert_allclose(labels, [want_l])
    assert coords.dtype == labels.dtype == np.float32


def test_sam_box_prompt_scales_each_axis_by_its_own_rounding() -> None:
    frame = SamFrame(np.zeros(1, np.float32), (100, 30), (1024, 307))  # 30 * 10.24 = 307.2
    coords, _ = sam_box_prompt(np.array([[3.0, 10.0, 27.0, 90.0]]), frame)
    np.testing.assert_allclose(coords, [[[30.7, 102.4], [276.3, 921.6]]], rtol=1e-6)


def test_best_mask_and_centroid() -> None:
    logits = np.full((3, 4, 5), -1.0)
    logits[1, 1:3, 2:5] = 2.0
    mask = best_mask(logits, np.array([0.1, 0.9, 0.5]))
    assert mask.sum() == 6
    assert mask_centroid(mask) == (3.0, 1.5)
    assert mask_centroid(np.zeros((4, 5), bool)) is None


@pytest.mark.parametrize("pad", [False, True])
def test_segmenter_end_to_end_onnx(model_dir: Path, pad: bool) -> None:
    seg = Segmenter(OnnxRunner(model_dir / "sam_encoder.onnx"),
                    OnnxRunner(model_dir / "sam_decoder.onnx"), SegmenterConfig(pad_point=pad))
    image = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    masks = seg.masks(image, [[8, 4, 40, 30], [0, 0, 64, 48]])
    expected = np.zeros((2, 48, 64), bool)
    expected[0, 4:30, 8:40] = True       # the decoder's best-IoU mask is the box itself
    expected[1] = True
    np.testing.assert_array_equal(masks, expected)
    assert seg.masks(image, np.zeros((0, 4))).shape == (0, 48, 64)
    with pytest.raises(InvalidInput, match=r"boxes_xyxy\[0\]"):
        seg.masks(image, [[10, 10, 5, 20]])


def test_segmenter_rejects_masks_of_another_size(model_dir: Path) -> None:
    decoder = Canned(OnnxRunner(model_dir / "sam_decoder.onnx").inputs,
                     {"masks": np.zeros((1, 1, 10, 10), np.float32),
                      "iou_predictions": np.zeros((1, 1), np.float32)})
    seg = Segmenter(OnnxRunner(model_dir / "sam_encoder.onnx"), decoder)
    with pytest.raises(ModelError, match=r"expected \[1,M,48,64\]"):
        seg.masks(np.zeros((48, 64, 3), np.uint8), [[0, 0, 5, 5]])


# --- stereo -------------------------------------------------------------------------

def test_stereo_preprocess_pads_edges_and_normalizes() -> None:
    rng = np.random.default_rng(2)
    left = rng.integers(0, 256, (50, 70, 3), dtype=np.uint8)
    lt, rt = stereo_preprocess(left, left, StereoNetConfig())
    assert lt.shape == rt.shape == (1, 3, 64, 96) and lt.dtype == np.float32
    np.testing.assert_array_equal(lt[0, :, :50, :70], left.transpose(2, 0, 1))  # raw 0..255
    np.testing.assert_array_equal(lt[0, :, 63, :70], left[49].T)               # edge rows
    np.testing.assert_array_equal(lt[0, :, 10, 95], left[10, 69])              # edge cols
    im, _ = stereo_preprocess(left, left, StereoNetConfig(normalization="imagenet"))
    np.testing.assert_allclose(im[0, :, 0, 0], (left[0, 0] / 255 - IMAGENET_MEAN) / IMAGENET_STD,
                               rtol=1e-5)
    assert stereo_preprocess(left, left, StereoNetConfig(), fixed_hw=(80, 80))[0].shape == (
        1, 3, 80, 80)


@pytest.mark.parametrize(("call", "field"), [
    (lambda: StereoNetConfig(normalization="zscore"), "normalization"),
    (lambda: stereo_preprocess(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8),
                               StereoNetConfig()), "right_rgb"),
    (lambda: stereo_preprocess(np.zeros((40, 40, 3), np.uint8), np.zeros((40, 40, 3), np.uint8),
                               StereoNetConfig(), fixed_hw=(32, 64)), "left_rgb"),
])
def test_stereo_input_errors(call: Any, field: str) -> None:
    with pytest.raises(InvalidInput) as err:
        call()
    assert err.value.field == field


def test_stereo_postprocess_crops_and_invalidates() -> None:
    raw = np.full((1, 1, 4, 6), 9.0, np.float32)
    raw[0, 0, :2, :3] = [[1.5, 0.0, -2.0], [np.inf, np.nan, 3.0]]
    d = stereo_postprocess(raw, (2, 3))
    np.testing.assert_array_equal(d, [[1.5, np.nan, np.nan], [np.nan, np.nan, 3.0]])
    assert d.dtype == np.float32
    np.testing.assert_array_equal(stereo_postprocess(raw[0], (2, 3)), d)  # [1, H, W]
    with pytest.raises(ModelError, match="covering 5x3"):
        stereo_postprocess(raw, (5, 3))


@pytest.mark.parametrize("file", ["stereo.onnx", "stereo_rank3.onnx", "stereo.ts"])
def test_stereo_end_to_end(model_dir: Path, file: str) -> None:
    net = ModelSet.load(model_dir, names=["stereo"], files=ModelFiles(stereo=file)).stereo
    assert net is not None
    left = np.random.default_rng(3).integers(0, 256, (50, 70, 3), dtype=np.uint8)
    left[0, :5, 0] = 0
    d = net.disparity(left, left[:, ::-1])
    expected = left[..., 0].astype(np.float32)   # the tiny net returns left's red channel
    expected[expected == 0] = np.nan
    np.testing.assert_array_equal(d, expected)


# --- re-ID --------------------------------------------------------------------------

def test_reid_crops_and_l2_normalize() -> None:
    image = np.zeros((40, 20, 3), np.uint8)
    image[:, :10] = (255, 0, 0)
    image[:, 10:] = (0, 0, 255)
    crops = reid_crops(image, np.array([[0.4, 0.5, 9.6, 39.2], [10, 0, 20, 40]]))
    assert crops.shape == (2, 3, 256, 128) and crops.dtype == np.float32
    red = (np.array([1.0, 0.0, 0.0]) - IMAGENET_MEAN) / IMAGENET_STD
    np.testing.assert_allclose(crops[0].reshape(3, -1).T, np.tile(red, (256 * 128, 1)),
                               rtol=1e-5)
    with pytest.raises(InvalidInput, match=r"boxes_xyxy\[1\]: no pixel inside"):
        reid_crops(image, np.array([[0, 0, 5, 5], [30, 0, 40, 10]]))
    np.testing.assert_allclose(l2_normalize(np.array([[3.0, 4.0], [0.0, 0.0]])),
                               [[0.6, 0.8], [0.0, 0.0]])


def test_reid_end_to_end(models: ModelSet, model_dir: Path) -> None:
    reid = models.reid
    assert reid is not None and reid.dim == 16
    image = np.random.default_rng(4).integers(0, 256, (60, 80, 3), dtype=np.uint8)
    boxes = np.array([[0, 0, 20, 40], [10, 5, 50, 55], [30, 10, 80, 60], [1, 1, 9, 9],
                      [40, 0, 60, 30]], float)
    emb = reid.embed(image, boxes)
    assert emb.shape == (5, 16) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(reid.embed(image, boxes[::-1]), emb[::-1], rtol=1e-5, atol=1e-6)
    assert reid.embed(image, []).shape == (0, 16)
    static = ReidNet(OnnxRunner(model_dir / "osnet_b4.onnx"))   # batch fixed at 4: 4 + 1 padded
    np.testing.assert_allclose(static.embed(image, boxes), emb, rtol=1e-4, atol=1e-5)
    small = ReidNet(OnnxRunner(model_dir / "osnet.onnx"), ReidConfig(max_batch=2))
    np.testing.assert_allclose(small.embed(image, boxes), emb, rtol=1e-4, atol=1e-5)


def test_reid_learns_a_free_feature_dim_from_a_probe(model_dir: Path) -> None:
    runner = Canned([t.spec() for t in REID_CONTRACT.inputs],
                    {"features": np.ones((1, 7), np.float32)})
    runner.outputs = [TensorSpec("features", ("N", "D"), np.dtype(np.float32))]
    net = ReidNet(runner)
    assert net.dim == 7 and runner.feeds[0]["images"].shape == (1, 3, 256, 128)
    assert net.embed(np.zeros((8, 8, 3), np.uint8), []).shape == (0, 7)


# --- contracts and the model set ----------------------------------------------------

def test_check_contract(model_dir: Path) -> None:
    assert check_contract(OnnxRunner(model_dir / "grounding_dino.onnx"), DETECTOR_CONTRACT) == []
    assert check_contract(OnnxRunner(model_dir / "gd_token_types.onnx"), DETECTOR_CONTRACT) == []
    assert check_contract(OnnxRunner(model_dir / "osnet_wrong.onnx"), REID_CONTRACT) == [
        "missing input 'images'", "unexpected input 'input' (the adapter cannot feed it)"]
    assert check_contract(OnnxRunner(model_dir / "osnet_small.onnx"), REID_CONTRACT) == [
        "input 'images' has shape [N,3,128,64], expected images float32 [N,3,256,128]"]
    problems = check_contract(OnnxRunner(model_dir / "stereo.onnx"), DETECTOR_CONTRACT)
    assert "missing input 'pixel_values'" in problems and "missing output 'logits'" in problems


def test_model_set_loads_what_is_named(models: ModelSet, model_dir: Path) -> None:
    assert models.loaded() == ["detector", "segmenter", "stereo", "reid"]
    only = ModelSet.load(model_dir, names=["reid"])
    assert only.loaded() == ["reid"] and only.detector is None and only.stereo is None
    image = np.random.default_rng(5).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    assert models.detector is not None and models.segmenter is not None
    boxes = [d.bbox_xyxy for d in models.detector.detect(image, ["car", "person"])]
    assert models.segmenter.masks(image, boxes).shape == (len(boxes), 48, 64)
    with pytest.raises(InvalidInput, match="unknown model 'lidar'; valid: detector, segmenter"):
        ModelSet.load(model_dir, names=["lidar"])


def test_missing_model_names_file_and_expected_inputs(tmp_path: Path, model_dir: Path) -> None:
    with pytest.raises(NotFound) as err:
        ModelSet.load(tmp_path, names=["reid"])
    assert str(tmp_path / "osnet.onnx") in err.value.message
    assert "expects inputs images float32 [N,3,256,128]" in err.value.message
    with pytest.raises(NotFound, match=r"x\.onnx: model file not found; the segmenter decoder "
                                       "expects inputs image_embeddings.*point_coords"):
        ModelSet.load(model_dir, names=["segmenter"], files=ModelFiles(sam_decoder="x.onnx"))
    with pytest.raises(NotFound, match=r"vocab_de\.txt: vocabulary file not found"):
        ModelSet.load(model_dir, names=["detector"], files=ModelFiles(vocab="vocab_de.txt"))


@pytest.mark.parametrize(("file", "needles"), [
    ("osnet_wrong.onnx", ["missing input 'images'", "got: input float32 [N,3,256]"]),
    ("osnet_small.onnx", ["input 'images' has shape [N,3,128,64]",
                          "got: images float32 [N,3,128,64]"]),
])
def test_off_contract_model_names_file_expected_and_got(model_dir: Path, file: str,
                                                        needles: list[str]) -> None:
    with pytest.raises(ModelError) as err:
        ModelSet.load(model_dir, names=["reid"], files=ModelFiles(reid=file))
    msg = err.value.message
    assert msg.startswith(str(model_dir / file))
    assert "Expected inputs: images float32 [N,3,256,128]" in msg
    for needle in needles:
        assert needle in msg


# --- pgg models check ---------------------------------------------------------------

def test_models_check_all_ok(model_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert pgg_main(["models", "check", "--dir", str(model_dir)]) == 0
    out = capsys.readouterr().out
    for name in ("detector", "segmenter", "stereo", "reid"):
        assert f"{name:<10} ok" in out


def test_models_check_failure_and_json(tmp_path: Path, model_dir: Path,
                                       capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("osnet.onnx", "stereo.onnx"):
        (tmp_path / name).write_bytes((model_dir / name).read_bytes())
    monkeypatch.setenv("PGG_MODEL_DIR", str(tmp_path))
    assert models_cli.main(["models", "check", "--models", "reid,stereo", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["models"]["reid"] == {"files": ["osnet.onnx"], "ok": True,
                                        "providers": ["CPUExecutionProvider"]}
    assert models_cli.main(["models", "check", "--models", "reid,detector"]) == 2
    out = capsys.readouterr().out
    assert "reid       ok" in out
    assert "detector   FAIL" in out and "grounding_dino.onnx: model file not found" in out


@pytest.mark.parametrize(("argv", "needle"), [
    (["models", "check", "--models", "reid,lidar"], "unknown model lidar"),
    (["models", "check", "--providers", "FooProvider"], "not available"),
    (["models", "check"], "set PGG_MODEL_DIR"),
])
def test_models_check_usage_errors(argv: list[str], needle: str, model_dir: Path,
                                   capsys: pytest.CaptureFixture[str],
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PGG_MODEL_DIR", raising=False)
    if needle != "set PGG_MODEL_DIR":
        argv = [*argv, "--dir", str(model_dir)]
    assert models_cli.main(argv) == 2
    assert needle in capsys.readouterr().err
