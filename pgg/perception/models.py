"""Learned perception models: contracts, adapters and the set the perception stage loads.

Each adapter is pure preprocess -> ``runner.run`` -> pure postprocess; the pure
halves are module functions, tested without a network:

* :class:`Detector` - zero-shot boxes from Grounding DINO (ONNX export of HF
  ``GroundingDinoForObjectDetection``): :func:`detector_preprocess`,
  :func:`build_prompt`, :func:`detector_postprocess`, :func:`nms`.
* :class:`Segmenter` - SAM's image encoder + prompt decoder (the official
  segment-anything ONNX split): :func:`sam_preprocess`, :func:`sam_box_prompt`,
  :func:`best_mask`, :func:`mask_centroid`.
* :class:`StereoNet` - a learned disparity net: :func:`stereo_preprocess`,
  :func:`stereo_postprocess`.
* :class:`ReidNet` - OSNet appearance embeddings: :func:`reid_crops`,
  :func:`l2_normalize`.

A :class:`ModelContract` states each network's tensor names, dtypes, ranks and
fixed dims; :func:`check_contract` lists how a loaded runner differs, and
:meth:`ModelSet.load` refuses such a file with a message naming the file, what
was expected and what it has. Images are uint8 RGB ``(H, W, 3)``; boxes are
``(x0, y0, x1, y1)`` pixels of the image passed in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
import numpy.typing as npt
from scipy.special import expit

from pgg.errors import InvalidInput, NotFound
from pgg.perception.runners import ModelError, Runner, RunnerConfig, TensorSpec, load_runner
from pgg.perception.tokenizer import DEFAULT_CLASSES as DEFAULT_CLASSES
from pgg.perception.tokenizer import WordPieceTokenizer, phrase_label
from pgg.perception.tokenizer import prompt_phrases as prompt_phrases

Array = npt.NDArray[Any]
Float32Array = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
UInt8Array = npt.NDArray[np.uint8]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
SAM_MEAN = (123.675, 116.28, 103.53)  # on 0..255 values
SAM_STD = (58.395, 57.12, 57.375)

# --- contracts ----------------------------------------------------------------------

Shape = tuple[int | str, ...]
"""A contract shape: ints must match a fixed model dim; strs name free dims."""


@dataclass(frozen=True)
class TensorContract:
    """One expected tensor: name, dtype and the shapes accepted (any one of them)."""

    name: str
    dtype: type[np.generic]
    shapes: tuple[Shape, ...]
    optional: bool = False

    def describe(self) -> str:
        """``name dtype [1,3,H,W]`` (alternatives joined by ``or``)."""
        dims = " or ".join("[" + ",".join(map(str, s)) + "]" for s in self.shapes)
        return f"{self.name} {np.dtype(self.dtype).name} {dims}" + (
            " (optional)" if self.optional else "")

    def spec(self) -> TensorSpec:
        """The first accepted shape as a :class:`TensorSpec` (for torch runners)."""
        return TensorSpec(self.name, self.shapes[0], np.dtype(self.dtype))


@dataclass(frozen=True)
class ModelContract:
    """What one network file must look like to its adapter."""

    role: str
    inputs: tuple[TensorContract, ...]
    outputs: tuple[TensorContract, ...]

    def describe_inputs(self) -> str:
        """Every expected input, ``; ``-separated."""
        return "; ".join(t.describe() for t in self.inputs)

    def describe_outputs(self) -> str:
        """Every expected output, ``; ``-separated."""
        return "; ".join(t.describe() for t in self.outputs)


def _t(name: str, dtype: type[np.generic], *shapes: Shape, optional: bool = False
       ) -> TensorContract:
    """Shorthand for a TensorContract accepting any of ``shapes``."""
    return TensorContract(name, dtype, shapes, optional)


F32, I64 = np.float32, np.int64
DETECTOR_CONTRACT = ModelContract(
    "detector",
    (_t("pixel_values", F32, (1, 3, "H", "W")), _t("input_ids", I64, (1, "T")),
     _t("attention_mask", I64, (1, "T")), _t("token_type_ids", I64, (1, "T"), optional=True)),
    (_t("logits", F32, (1, "Q", "T")), _t("pred_boxes", F32, (1, "Q", 4))))
SAM_ENCODER_CONTRACT = ModelContract(
    "segmenter encoder", (_t("image", F32, (1, 3, 1024, 1024)),),
    (_t("image_embeddings", F32, (1, 256, 64, 64)),))
SAM_DECODER_CONTRACT = ModelContract(
    "segmenter decoder",
    (_t("image_embeddings", F32, (1, 256, 64, 64)), _t("point_coords", F32, (1, "N", 2)),
     _t("point_labels", F32, (1, "N")), _t("mask_input", F32, (1, 1, 256, 256)),
     _t("has_mask_input", F32, (1,)), _t("orig_im_size", F32, (2,))),
    (_t("masks", F32, (1, "M", "H", "W")), _t("iou_predictions", F32, (1, "M"))))
STEREO_CONTRACT = ModelContract(
    "stereo", (_t("left", F32, (1, 3, "H", "W")), _t("right", F32, (1, 3, "H", "W"))),
    (_t("disparity", F32, (1, 1, "H", "W"), (1, "H", "W")),))
REID_CONTRACT = ModelContract(
    "reid", (_t("images", F32, ("N", 3, 256, 128)),), (_t("features", F32, ("N", "D")),))


def _shape_problem(got: tuple[Any, ...], want: tuple[Shape, ...]) -> str | None:
    """None when ``got`` fits one of ``want``, else a description of ``got``."""
    for shape in want:
        if len(shape) == len(got) and all(
                not (isinstance(w, int) and isinstance(g, int) and g != w)
                for g, w in zip(got, shape, strict=True)):
            return None
    dims = ",".join("?" if d is None else str(d) for d in got)
    return f"shape [{dims}]"


def check_contract(runner: Runner, contract: ModelContract) -> list[str]:
    """How ``runner``'s tensors differ from ``contract``; empty when they match.

    Checked: every required input and every output present; no input the
    adapter cannot feed; input dtypes; ranks; fixed dims (a free dim on
    either side matches anything). Torch runners take their specs from the
    contract, so only their run-time outputs can disagree.
    """
    problems: list[str] = []
    got_in = {s.name: s for s in runner.inputs}
    for want in contract.inputs:
        spec = got_in.get(want.name)
        if spec is None:
            if not want.optional:
                problems.append(f"missing input {want.name!r}")
            continue
        if spec.dtype != np.dtype(want.dtype):
            problems.append(f"input {want.name!r} is {spec.dtype.name}, expected "
                            f"{np.dtype(want.dtype).name}")
        bad = _shape_problem(spec.shape, want.shapes)
        if bad:
            problems.append(f"input {want.name!r} has {bad}, expected {want.describe()}")
    known = {t.name for t in contract.inputs}
    problems += [f"unexpected input {n!r} (the adapter cannot feed it)"
                 for n in got_in if n not in known]
    got_out = {s.name: s for s in runner.outputs}
    for want in contract.outputs:
        spec = got_out.get(want.name)
        if spec is None:
            problems.append(f"missing output {want.name!r}")
            continue
        bad = _shape_problem(spec.shape, want.shapes)
        if bad:
            problems.append(f"output {want.name!r} has {bad}, expected {want.describe()}")
    return problems


# --- shared checks and transforms ---------------------------------------------------

def as_rgb(image: npt.ArrayLike, field: str = "image_rgb") -> UInt8Array:
    """``image`` as uint8 ``(H, W, 3)``, or InvalidInput naming ``field`` and what it got."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3 or arr.size == 0:
        raise InvalidInput(field, f"expected uint8 (H, W, 3) RGB, got {arr.dtype} "
                                  f"{tuple(arr.shape)}")
    return arr


def as_boxes(boxes: npt.ArrayLike, field: str = "boxes_xyxy") -> FloatArray:
    """``boxes`` as finite float64 ``(K, 4)`` with x1 > x0, y1 > y0; ``[]`` gives (0, 4)."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 4))
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise InvalidInput(field, f"expected shape (K, 4), got {tuple(arr.shape)}")
    bad = ~np.isfinite(arr).all(axis=1) | (arr[:, 2] <= arr[:, 0]) | (arr[:, 3] <= arr[:, 1])
    if bad.any():
        raise InvalidInput(f"{field}[{int(np.flatnonzero(bad)[0])}]",
                           "must be finite with x1 > x0 and y1 > y0")
    return arr


def normalize_chw(image: UInt8Array, mean: Sequence[float], std: Sequence[float]) -> Float32Array:
    """``(x - mean) / std`` per channel of a uint8 ``(H, W, 3)`` image -> float32 ``(3, H, W)``.

    ``mean``/``std`` are on the 0..255 scale.
    """
    x = (image.astype(np.float32) - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def _resize(image: UInt8Array, hw: tuple[int, int]) -> UInt8Array:
    """Bilinear resize of a uint8 image to ``hw = (h, w)`` (no copy when already there)."""
    if image.shape[:2] == hw:
        return image
    return np.asarray(cv2.resize(image, (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR),
                      dtype=np.uint8)


def _fixed(spec: TensorSpec, axes: tuple[int, int]) -> tuple[int, int] | None:
    """The spec's ``(h, w)`` at ``axes`` when both are fixed, else None."""
    h, w = spec.shape[axes[0]], spec.shape[axes[1]]
    return (h, w) if isinstance(h, int) and isinstance(w, int) else None


def _spec(runner: Runner, name: str) -> TensorSpec:
    """The runner's input spec named ``name``; ModelError when it has none."""
    for spec in runner.inputs:
        if spec.name == name:
            return spec
    raise ModelError(f"runner has no input {name!r}; inputs: "
                     f"{', '.join(s.describe() for s in runner.inputs)}")


# --- detector -----------------------------------------------------------------------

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


# --- segmenter ----------------------------------------------------------------------

@dataclass(frozen=True)
class SegmenterConfig:
    """SAM prompting.

    Attributes:
        image_size: encoder input side, px (SAM: 1024).
        pad_point: append SAM's padding point ``(0, 0)`` label -1 to each box
            prompt. SAM's prompt encoder pads only point prompts without a box
            (``pad=(boxes is None)``), and the segment-anything ONNX notebook
            feeds a box as its two corners alone, so the default is False; set
            True for exports that need a fixed point count of 3.
    """

    image_size: int = 1024
    pad_point: bool = False


class SamFrame(NamedTuple):
    """The encoder input and the sizes needed to map prompts into it."""

    image: Float32Array
    """``[1, 3, S, S]`` float32, SAM-normalized, zero-padded bottom/right."""
    orig_hw: tuple[int, int]
    resized_hw: tuple[int, int]


def sam_preprocess(image_rgb: UInt8Array, size: int = 1024) -> SamFrame:
    """Resize the longest side to ``size`` (SAM's rounding), normalize, pad to ``size``^2."""
    h, w = image_rgb.shape[:2]
    scale = size / max(h, w)
    hw = (int(h * scale + 0.5), int(w * scale + 0.5))
    x = normalize_chw(_resize(image_rgb, hw), SAM_MEAN, SAM_STD)
    out = np.zeros((1, 3, size, size), dtype=np.float32)
    out[0, :, :hw[0], :hw[1]] = x
    return SamFrame(out, (h, w), hw)


def sam_box_prompt(boxes_xyxy: FloatArray, frame: SamFrame, pad_point: bool = False
                   ) -> tuple[Float32Array, Float32Array]:
    """Decoder ``point_coords (K, P, 2)`` and ``point_labels (K, P)`` for K boxes.

    Each box is its top-left (label 2) and bottom-right (label 3) corner,
    mapped into the resized frame per axis as SAM's ``apply_coords`` does; with
    ``pad_point`` a ``(0, 0)`` label -1 point follows (P = 3, else 2).
    """
    sy = frame.resized_hw[0] / frame.orig_hw[0]
    sx = frame.resized_hw[1] / frame.orig_hw[1]
    coords = boxes_xyxy.reshape(-1, 2, 2) * np.array([sx, sy])
    labels = np.tile(np.array([2.0, 3.0]), (len(boxes_xyxy), 1))
    if pad_point:
        coords = np.concatenate([coords, np.zeros((len(coords), 1, 2))], axis=1)
        labels = np.concatenate([labels, -np.ones((len(labels), 1))], axis=1)
    return coords.astype(np.float32), labels.astype(np.float32)


def best_mask(mask_logits: Array, iou_predictions: Array) -> BoolArray:
    """The mask ``(H, W)`` of the best predicted IoU among ``mask_logits (M, H, W)``; > 0 = in."""
    return np.asarray(mask_logits[int(np.argmax(iou_predictions))] > 0.0)


def mask_centroid(mask: npt.ArrayLike) -> tuple[float, float] | None:
    """Pixel ``(x, y)`` mean of a boolean ``(H, W)`` mask's pixels; None when empty."""
    ys, xs = np.nonzero(np.asarray(mask, dtype=bool))
    if xs.size == 0:
        return None
    return float(xs.mean()), float(ys.mean())


class Segmenter:
    """Box-prompted masks from a SAM encoder/decoder pair (one encoder run per image)."""

    def __init__(self, encoder: Runner, decoder: Runner,
                 config: SegmenterConfig | None = None) -> None:
        self.encoder = encoder
        self.decoder = decoder
        self.config = config or SegmenterConfig()

    @property
    def runners(self) -> list[Runner]:
        """Encoder, decoder."""
        return [self.encoder, self.decoder]

    def masks(self, image_rgb: npt.ArrayLike, boxes_xyxy: npt.ArrayLike) -> BoolArray:
        """One boolean ``(H, W)`` mask per box -> ``(K, H, W)``; no boxes -> ``(0, H, W)``.

        The decoder runs once per box (the official export takes one prompt set).

        Raises:
            InvalidInput: a bad image or box.
            ModelError: the decoder's masks are not the image's size.
        """
        image = as_rgb(image_rgb)
        boxes = as_boxes(boxes_xyxy)
        h, w = image.shape[:2]
        out = np.zeros((len(boxes), h, w), dtype=bool)
        if not len(boxes):
            return out
        frame = sam_preprocess(image, self.config.image_size)
        embedding = self.encoder.run({"image": frame.image})["image_embeddings"]
        coords, labels = sam_box_prompt(boxes, frame, self.config.pad_point)
        fixed = {"image_embeddings": embedding,
                 "mask_input": np.zeros((1, 1, 256, 256), dtype=np.float32),
                 "has_mask_input": np.zeros(1, dtype=np.float32),
                 "orig_im_size": np.array([h, w], dtype=np.float32)}
        for k in range(len(boxes)):
            res = self.decoder.run({**fixed, "point_coords": coords[k:k + 1],
                                    "point_labels": labels[k:k + 1]})
            masks = res["masks"]
            if masks.shape[-2:] != (h, w):
                raise ModelError(f"segmenter decoder returned masks {masks.shape}, expected "
                                 f"[1,M,{h},{w}] (orig_im_size)")
            out[k] = best_mask(masks[0], res["iou_predictions"][0])
        return out


# --- stereo -------------------------------------------------------------------------

#: Input normalizations by name: (mean, std) on the 0..255 scale.
STEREO_NORMALIZATIONS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "raw": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
    "unit": ((0.0, 0.0, 0.0), (255.0, 255.0, 255.0)),
    "imagenet": (tuple(255.0 * m for m in IMAGENET_MEAN), tuple(255.0 * s for s in IMAGENET_STD)),
}


@dataclass(frozen=True)
class StereoNetConfig:
    """Stereo net input handling.

    Attributes:
        normalization: ``raw`` (0..255 floats: FoundationStereo, RAFT-Stereo
            normalize inside the net), ``unit`` (0..1) or ``imagenet``.
        multiple: H and W are padded (edge-replicated, bottom/right) up to a
            multiple of this (the net's total stride); ignored when the model
            has static H, W, which are then padded to exactly.
    """

    normalization: str = "raw"
    multiple: int = 32

    def __post_init__(self) -> None:
        """Reject unknown normalization names and a non-positive multiple."""
        if self.normalization not in STEREO_NORMALIZATIONS:
            raise InvalidInput("normalization", f"unknown {self.normalization!r}; valid: "
                               f"{', '.join(STEREO_NORMALIZATIONS)}")
        if self.multiple < 1:
            raise InvalidInput("multiple", f"must be >= 1, got {self.multiple}")


def stereo_preprocess(left_rgb: UInt8Array, right_rgb: UInt8Array, config: StereoNetConfig,
                      fixed_hw: tuple[int, int] | None = None
                      ) -> tuple[Float32Array, Float32Array]:
    """``left``, ``right`` float32 ``[1, 3, Hp, Wp]``: normalized, padded bottom/right.

    Raises:
        InvalidInput: the images differ in shape or exceed a static model size.
    """
    if left_rgb.shape != right_rgb.shape:
        raise InvalidInput("right_rgb", f"shape {right_rgb.shape} differs from left "
                                        f"{left_rgb.shape}")
    h, w = left_rgb.shape[:2]
    m = config.multiple
    hp, wp = fixed_hw or (math.ceil(h / m) * m, math.ceil(w / m) * m)
    if hp < h or wp < w:
        raise InvalidInput("left_rgb", f"{h}x{w} exceeds the model's static input {hp}x{wp}")
    mean, std = STEREO_NORMALIZATIONS[config.normalization]
    pad = ((0, 0), (0, hp - h), (0, wp - w))
    left = np.pad(normalize_chw(left_rgb, mean, std), pad, mode="edge")[None]
    right = np.pad(normalize_chw(right_rgb, mean, std), pad, mode="edge")[None]
    return left, right


def stereo_postprocess(disparity: Array, hw: tuple[int, int]) -> Float32Array:
    """float32 ``(H, W)`` disparity px from ``[1,1,Hp,Wp]``/``[1,Hp,Wp]``: padding cropped,
    values <= 0 or non-finite set to NaN."""
    if disparity.ndim not in (3, 4) or disparity.shape[-2] < hw[0] or disparity.shape[-1] < hw[1]:
        raise ModelError(f"stereo net returned disparity {disparity.shape}, expected "
                         f"[1,1,H,W] or [1,H,W] covering {hw[0]}x{hw[1]}")
    d = disparity.reshape(disparity.shape[-2:])[:hw[0], :hw[1]].astype(np.float32)
    d[~(np.isfinite(d) & (d > 0))] = np.nan
    return d


class StereoNet:
    """Disparity of a rectified RGB pair from a stereo runner."""

    def __init__(self, runner: Runner, config: StereoNetConfig | None = None) -> None:
        self.runner = runner
        self.config = config or StereoNetConfig()
        self._fixed_hw = _fixed(_spec(runner, "left"), (2, 3))

    @property
    def runners(self) -> list[Runner]:
        """The one network."""
        return [self.runner]

    def disparity(self, left_rgb: npt.ArrayLike, right_rgb: npt.ArrayLike) -> Float32Array:
        """float32 ``(H, W)`` left-image disparity px, NaN where invalid."""
        left, right = as_rgb(left_rgb, "left_rgb"), as_rgb(right_rgb, "right_rgb")
        lt, rt = stereo_preprocess(left, right, self.config, self._fixed_hw)
        out = self.runner.run({"left": lt, "right": rt})["disparity"]
        return stereo_postprocess(out, (left.shape[0], left.shape[1]))


# --- re-identification --------------------------------------------------------------

@dataclass(frozen=True)
class ReidConfig:
    """Re-ID batching: ``max_batch`` crops per run (a static batch dim overrides it)."""

    max_batch: int = 32


def reid_crops(image_rgb: UInt8Array, boxes_xyxy: FloatArray, hw: tuple[int, int] = (256, 128)
               ) -> Float32Array:
    """``(N, 3, h, w)`` float32 ImageNet-normalized crops of ``boxes_xyxy`` (outward-rounded).

    Raises:
        InvalidInput: a box with no pixel inside the image.
    """
    h, w = image_rgb.shape[:2]
    lo = np.floor(boxes_xyxy[:, :2]).astype(int).clip(0, [w, h])
    hi = np.ceil(boxes_xyxy[:, 2:]).astype(int).clip(0, [w, h])
    empty = np.flatnonzero((hi <= lo).any(axis=1))
    if empty.size:
        raise InvalidInput(f"boxes_xyxy[{int(empty[0])}]", f"no pixel inside the {w}x{h} image")
    crops = np.stack([_resize(np.ascontiguousarray(image_rgb[y0:y1, x0:x1]), hw)
                      for (x0, y0), (x1, y1) in zip(lo, hi, strict=True)])
    mean = np.asarray([255.0 * m for m in IMAGENET_MEAN], np.float32)
    std = np.asarray([255.0 * s for s in IMAGENET_STD], np.float32)
    return np.ascontiguousarray(((crops.astype(np.float32) - mean) / std).transpose(0, 3, 1, 2))


def l2_normalize(features: Array) -> Float32Array:
    """Rows of ``features (N, D)`` scaled to unit L2 norm (zero rows stay zero), float32."""
    f = np.asarray(features, dtype=np.float32)
    return np.asarray(f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12),
                      dtype=np.float32)


class ReidNet:
    """L2-normalized appearance embeddings of image crops from an OSNet-style runner."""

    def __init__(self, runner: Runner, config: ReidConfig | None = None) -> None:
        self.runner = runner
        self.config = config or ReidConfig()
        spec = _spec(runner, "images")
        self.crop_hw = _fixed(spec, (2, 3)) or (256, 128)
        self._static_batch = spec.shape[0] if isinstance(spec.shape[0], int) else None
        outputs = {o.name: o for o in runner.outputs}
        if "features" not in outputs:
            raise ModelError(f"re-ID runner has no output 'features'; outputs: "
                             f"{', '.join(outputs)}")
        dim = outputs["features"].shape[-1]
        if not isinstance(dim, int):  # free in the graph: learn it from one zero crop
            probe = np.zeros((self._static_batch or 1, 3, *self.crop_hw), dtype=np.float32)
            dim = int(runner.run({"images": probe})["features"].shape[-1])
        self.dim = dim

    @property
    def runners(self) -> list[Runner]:
        """The one network."""
        return [self.runner]

    def embed(self, image_rgb: npt.ArrayLike, boxes_xyxy: npt.ArrayLike) -> Float32Array:
        """float32 ``(N, D)`` unit-norm embeddings of the boxes' crops; no boxes -> ``(0, D)``."""
        image = as_rgb(image_rgb)
        boxes = as_boxes(boxes_xyxy)
        if not len(boxes):
            return np.zeros((0, self.dim), dtype=np.float32)
        crops = reid_crops(image, boxes, self.crop_hw)
        step = self._static_batch or self.config.max_batch
        parts = []
        for i in range(0, len(crops), step):
            chunk = crops[i:i + step]
            n = len(chunk)
            if self._static_batch and n < step:  # a static batch is filled with zeros
                chunk = np.concatenate([chunk, np.zeros((step - n, *chunk.shape[1:]),
                                                        dtype=np.float32)])
            parts.append(self.runner.run({"images": chunk})["features"][:n])
        return l2_normalize(np.concatenate(parts))


# --- the model set ------------------------------------------------------------------

MODEL_NAMES = ("detector", "segmenter", "stereo", "reid")


@dataclass(frozen=True)
class ModelFiles:
    """File names inside the model directory (``.onnx``, or ``.pt``/``.ts``/``.pt2`` torch)."""

    detector: str = "grounding_dino.onnx"
    vocab: str = "vocab.txt"
    sam_encoder: str = "sam_encoder.onnx"
    sam_decoder: str = "sam_decoder.onnx"
    stereo: str = "stereo.onnx"
    reid: str = "osnet.onnx"


@dataclass(frozen=True)
class AdapterOptions:
    """Pre/postprocessing options of the four adapters."""

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    segmenter: SegmenterConfig = field(default_factory=SegmenterConfig)
    stereo: StereoNetConfig = field(default_factory=StereoNetConfig)
    reid: ReidConfig = field(default_factory=ReidConfig)


def open_runner(path: Path, contract: ModelContract, config: RunnerConfig) -> Runner:
    """Load ``path`` and check it against ``contract``.

    Raises:
        NotFound: the file is missing (the message names it and the expected inputs).
        ModelError: it breaks the contract (file, problems, expected and got).
    """
    if not path.is_file():
        raise NotFound(f"{path}: model file not found; the {contract.role} expects inputs "
                       f"{contract.describe_inputs()}")
    runner = load_runner(path, config, inputs=[t.spec() for t in contract.inputs
                                                if not t.optional],
                         outputs=[t.spec() for t in contract.outputs])
    problems = check_contract(runner, contract)
    if problems:
        raise ModelError(
            f"{path}: does not match the {contract.role} contract: {'; '.join(problems)}. "
            f"Expected inputs: {contract.describe_inputs()}; got: "
            f"{'; '.join(s.describe() for s in runner.inputs)}. Expected outputs: "
            f"{contract.describe_outputs()}; got: "
            f"{'; '.join(s.describe() for s in runner.outputs)}")
    return runner


Adapter = Detector | Segmenter | StereoNet | ReidNet


def load_model(name: str, model_dir: str | Path, config: RunnerConfig | None = None,
               files: ModelFiles | None = None, options: AdapterOptions | None = None
               ) -> Adapter:
    """Load one adapter (``detector``, ``segmenter``, ``stereo`` or ``reid``) from ``model_dir``.

    Raises:
        InvalidInput: an unknown name.
        NotFound / ModelError: see :func:`open_runner`.
    """
    d, cfg = Path(model_dir), config or RunnerConfig()
    f, opt = files or ModelFiles(), options or AdapterOptions()
    if name == "detector":
        runner = open_runner(d / f.detector, DETECTOR_CONTRACT, cfg)
        return Detector(runner, WordPieceTokenizer.from_file(d / f.vocab), opt.detector)
    if name == "segmenter":
        return Segmenter(open_runner(d / f.sam_encoder, SAM_ENCODER_CONTRACT, cfg),
                         open_runner(d / f.sam_decoder, SAM_DECODER_CONTRACT, cfg),
                         opt.segmenter)
    if name == "stereo":
        return StereoNet(open_runner(d / f.stereo, STEREO_CONTRACT, cfg), opt.stereo)
    if name == "reid":
        return ReidNet(open_runner(d / f.reid, REID_CONTRACT, cfg), opt.reid)
    raise InvalidInput("names", f"unknown model {name!r}; valid: {', '.join(MODEL_NAMES)}")


@dataclass
class ModelSet:
    """The learned models the perception stage uses; each None when not configured."""

    detector: Detector | None = None
    segmenter: Segmenter | None = None
    stereo: StereoNet | None = None
    reid: ReidNet | None = None

    @classmethod
    def load(cls, model_dir: str | Path, config: RunnerConfig | None = None,
             names: Sequence[str] = MODEL_NAMES, files: ModelFiles | None = None,
             options: AdapterOptions | None = None) -> ModelSet:
        """Load the models in ``names`` from ``model_dir``; the others stay None.

        A configured model that is missing or off-contract fails the whole
        load (start-up should stop, not run half-blind).

        Raises:
            InvalidInput: an unknown name.
            NotFound / ModelError: see :func:`open_runner`.
        """
        unknown = [n for n in names if n not in MODEL_NAMES]
        if unknown:
            raise InvalidInput("names", f"unknown model {unknown[0]!r}; valid: "
                               f"{', '.join(MODEL_NAMES)}")
        models = cls()
        for name in names:
            setattr(models, name, load_model(name, model_dir, config, files, options))
        return models

    def loaded(self) -> list[str]:
        """Names of the models present."""
        return [n for n in MODEL_NAMES if getattr(self, n) is not None]
