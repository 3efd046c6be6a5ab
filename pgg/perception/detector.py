"""Zero-shot detection: the Grounding DINO adapter and its pure pre/postprocessing.

:class:`Detector` runs an ONNX export of HF ``GroundingDinoForObjectDetection``
as :func:`detector_preprocess` + :func:`build_prompt` -> ``runner.run`` ->
:func:`detector_postprocess` (with :func:`nms`); the pure halves are tested
without a network.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.special import expit

from pgg.errors import InvalidInput
from pgg.perception.contracts import _fixed, _spec
from pgg.perception.runners import ModelError, Runner
from pgg.perception.tokenizer import WordPieceTokenizer, phrase_label
from pgg.perception.transforms import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    _resize,
    as_rgb,
    normalize_chw,
)

Array = npt.NDArray[Any]
Float32Array = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class DetectorConfig:
    """Grounding DINO pre/postprocessing.

    Attributes:
        short_side: resize target of the shorter image side, px (HF: 800).
        long_side_max: cap on the longer side, px (HF: 1333); smaller is faster
            and loses small, far objects.
        box_threshold: keep a query whose best phrase-token probability exceeds this.
        text_threshold: a phrase is assigned only when its mean token
            probability exceeds this; a box with no such phrase is dropped.
        nms_iou: class-wise NMS overlap above which the lower-scored box goes.
        max_text_tokens: text encoder length incl. [CLS]/[SEP]; phrases that do
            not fit are left out.
    """

    short_side: int = 800
    long_side_max: int = 1333
    box_threshold: float = 0.35
    text_threshold: float = 0.25
    nms_iou: float = 0.5
    max_text_tokens: int = 256


class DetectedBox(NamedTuple):
    """One zero-shot detection: label in LABELS (None if the phrase maps to none)."""

    label: str | None
    phrase: str
    score: float
    bbox_xyxy: tuple[float, float, float, float]


class TextPrompt(NamedTuple):
    """Token ids of ``"p1 . p2 . ... ."`` framed by [CLS]/[SEP], and each phrase's span."""

    phrases: tuple[str, ...]
    spans: tuple[tuple[int, int], ...]
    """Half-open token index ranges ``[start, end)`` of each phrase in ``input_ids``."""
    input_ids: npt.NDArray[np.int64]


def detector_resize_shape(h: int, w: int, short_side: int = 800, long_side_max: int = 1333
                          ) -> tuple[int, int]:
    """``(h, w)`` after the DETR/HF aspect-keeping resize (short side -> ``short_side``).

    When the long side would exceed ``long_side_max`` the short-side target is
    lowered to ``round(long_side_max * short / long)`` first, as HF does.
    """
    size = short_side
    lo, hi = float(min(h, w)), float(max(h, w))
    if hi / lo * size > long_side_max:
        size = round(long_side_max * lo / hi)
    if (h <= w and h == size) or (w <= h and w == size):
        return h, w
    if w < h:
        return int(size * h / w), size
    return size, int(size * w / h)


def detector_preprocess(image_rgb: UInt8Array, config: DetectorConfig,
                        fixed_hw: tuple[int, int] | None = None) -> Float32Array:
    """``pixel_values`` float32 ``[1, 3, h, w]``: resized, /255, ImageNet mean/std.

    ``fixed_hw``: the size of a model exported with static H, W (the image is
    stretched to it; boxes are normalized, so pixel coordinates stay right).
    """
    h, w = image_rgb.shape[:2]
    hw = fixed_hw or detector_resize_shape(h, w, config.short_side, config.long_side_max)
    mean = [255.0 * m for m in IMAGENET_MEAN]
    std = [255.0 * s for s in IMAGENET_STD]
    return normalize_chw(_resize(image_rgb, hw), mean, std)[None]


def build_prompt(tokenizer: WordPieceTokenizer, phrases: Sequence[str],
                 max_tokens: int = 256) -> TextPrompt:
    """Tokenize ``phrases`` as the caption ``"p1 . p2 . ... ."`` keeping each phrase's span.

    Empty and repeated phrases are skipped; phrases past ``max_tokens`` are left out.

    Raises:
        InvalidInput: no phrase left.
    """
    dot = tokenizer.ids(tokenizer.tokenize("."))
    ids, spans, kept = [tokenizer.cls_id], [], []
    for phrase in phrases:
        text = " ".join(phrase.lower().split())
        pieces = tokenizer.ids(tokenizer.tokenize(text))
        if not pieces or text in kept:
            continue
        if len(ids) + len(pieces) + len(dot) + 1 > max_tokens:
            break
        spans.append((len(ids), len(ids) + len(pieces)))
        kept.append(text)
        ids += pieces + dot
    if not kept:
        raise InvalidInput("phrases", "no non-empty phrase fits the text encoder")
    ids.append(tokenizer.sep_id)
    return TextPrompt(tuple(kept), tuple(spans), np.asarray(ids, dtype=np.int64))


def box_iou(a: FloatArray, b: FloatArray) -> FloatArray:
    """Pairwise IoU ``(len(a), len(b))`` of xyxy boxes."""
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0.0, None), axis=2)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=1)
    return np.asarray(inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-12))


def nms(boxes: FloatArray, scores: FloatArray, groups: npt.NDArray[np.int64],
        iou_threshold: float) -> npt.NDArray[np.int64]:
    """Indices kept by greedy class-wise NMS, best score first.

    Boxes of different ``groups`` never suppress each other: each group is
    shifted to its own disjoint coordinate range, then one NMS runs.
    """
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    shifted = boxes + (groups * (boxes.max() + 1.0))[:, None]
    order = np.argsort(-scores, kind="stable")
    keep: list[int] = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        order = rest[box_iou(shifted[i:i + 1], shifted[rest])[0] <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


def detector_postprocess(logits: Array, boxes: Array, prompt: TextPrompt,
                         image_hw: tuple[int, int], config: DetectorConfig) -> list[DetectedBox]:
    """Detections from one image's ``logits (Q, T')`` and ``pred_boxes (Q, 4)``.

    Token probabilities are ``sigmoid(logits)``; columns past the prompt's T
    tokens (HF pads to 256 with -inf) are ignored. A query's score is its max
    probability over phrase tokens ([CLS], [SEP] and the ``.`` separators name
    no class); kept when above ``box_threshold``. Its phrase is the one with
    the highest mean token probability, required above ``text_threshold``.
    Boxes (normalized cx, cy, w, h) become xyxy pixels of the original
    ``image_hw`` image, clipped to it; then class-wise NMS by label (by phrase
    when unmapped).
    """
    t = len(prompt.input_ids)
    if logits.ndim != 2 or boxes.shape != (logits.shape[0], 4) or logits.shape[1] < t:
        raise ModelError(f"detector outputs logits {logits.shape} / pred_boxes {boxes.shape} "
                         f"do not fit a prompt of {t} tokens")
    probs = expit(logits[:, :t].astype(np.float64))
    phrase_tokens = np.zeros(t, dtype=bool)
    for start, end in prompt.spans:
        phrase_tokens[start:end] = True
    score = probs[:, phrase_tokens].max(axis=1)
    means = np.stack([probs[:, s:e].mean(axis=1) for s, e in prompt.spans], axis=1)
    best = means.argmax(axis=1)
    keep = (score > config.box_threshold) & (means[np.arange(len(best)), best]
                                             > config.text_threshold)
    h, w = image_hw
    cx, cy, bw, bh = boxes[keep].astype(np.float64).T
    xyxy = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
    xyxy = np.clip(xyxy * np.array([w, h, w, h], dtype=np.float64), 0.0,
                   np.array([w, h, w, h], dtype=np.float64))
    which, score = best[keep], score[keep]
    solid = (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1])
    xyxy, which, score = xyxy[solid], which[solid], score[solid]
    labels = [phrase_label(prompt.phrases[i]) for i in which]
    keys = [lab or f"phrase:{prompt.phrases[i]}" for lab, i in zip(labels, which, strict=True)]
    group_of = {k: n for n, k in enumerate(dict.fromkeys(keys))}
    groups = np.asarray([group_of[k] for k in keys], dtype=np.int64)
    return [DetectedBox(labels[i], prompt.phrases[which[i]], float(score[i]),
                        (float(xyxy[i, 0]), float(xyxy[i, 1]), float(xyxy[i, 2]),
                         float(xyxy[i, 3])))
            for i in nms(xyxy, score, groups, config.nms_iou)]


class Detector:
    """Zero-shot detection with a Grounding DINO runner and its WordPiece vocabulary."""

    def __init__(self, runner: Runner, tokenizer: WordPieceTokenizer,
                 config: DetectorConfig | None = None) -> None:
        self.runner = runner
        self.tokenizer = tokenizer
        self.config = config or DetectorConfig()
        self._fixed_hw = _fixed(_spec(runner, "pixel_values"), (2, 3))
        self._token_types = any(s.name == "token_type_ids" for s in runner.inputs)

    @property
    def runners(self) -> list[Runner]:
        """The one network."""
        return [self.runner]

    def detect(self, image_rgb: npt.ArrayLike, phrases: Sequence[str]) -> list[DetectedBox]:
        """Boxes for ``phrases`` in ``image_rgb`` (uint8 RGB ``(H, W, 3)``), best first.

        Raises:
            InvalidInput: a bad image or no usable phrase.
        """
        image = as_rgb(image_rgb)
        prompt = build_prompt(self.tokenizer, phrases, self.config.max_text_tokens)
        ids = prompt.input_ids[None]
        pixels = detector_preprocess(image, self.config, self._fixed_hw)
        feeds: dict[str, Array] = {"pixel_values": pixels, "input_ids": ids,
                                   "attention_mask": np.ones_like(ids)}
        if self._token_types:
            feeds["token_type_ids"] = np.zeros_like(ids)
        out = self.runner.run(feeds)
        return detector_postprocess(out["logits"][0], out["pred_boxes"][0], prompt,
                                    (image.shape[0], image.shape[1]), self.config)
