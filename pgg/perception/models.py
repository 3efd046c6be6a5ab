"""Learned perception models: the set the perception stage loads, its contracts and adapters.

Each adapter is pure preprocess -> ``runner.run`` -> pure postprocess; the pure
halves are module functions, tested without a network. One module each:

* :class:`Detector` (:mod:`pgg.perception.detector`) - zero-shot boxes from
  Grounding DINO (ONNX export of HF ``GroundingDinoForObjectDetection``):
  :func:`detector_preprocess`, :func:`build_prompt`, :func:`detector_postprocess`,
  :func:`nms`.
* :class:`Segmenter` (:mod:`pgg.perception.segmenter`) - SAM's image encoder +
  prompt decoder (the official segment-anything ONNX split): :func:`sam_preprocess`,
  :func:`sam_box_prompt`, :func:`best_mask`, :func:`mask_centroid`.
* :class:`StereoNet` (:mod:`pgg.perception.stereo_net`) - a learned disparity
  net: :func:`stereo_preprocess`, :func:`stereo_postprocess`.
* :class:`ReidNet` (:mod:`pgg.perception.reid_net`) - OSNet appearance
  embeddings: :func:`reid_crops`, :func:`l2_normalize`.

A :class:`ModelContract` (:mod:`pgg.perception.contracts`) states each network's
tensor names, dtypes, ranks and fixed dims; :func:`check_contract` lists how a
loaded runner differs, and :meth:`ModelSet.load` (here, with :func:`load_model`
and :func:`open_runner`) refuses such a file with a message naming the file, what
was expected and what it has. Images are uint8 RGB ``(H, W, 3)``; boxes are
``(x0, y0, x1, y1)`` pixels of the image passed in; their checks and the shared
transforms are in :mod:`pgg.perception.transforms`. Their names are re-exported
here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pgg.errors import InvalidInput, NotFound
from pgg.perception.contracts import (
    DETECTOR_CONTRACT,
    REID_CONTRACT,
    SAM_DECODER_CONTRACT,
    SAM_ENCODER_CONTRACT,
    STEREO_CONTRACT,
    ModelContract,
    Shape,
    TensorContract,
    check_contract,
)
from pgg.perception.detector import (
    DetectedBox,
    Detector,
    DetectorConfig,
    TextPrompt,
    box_iou,
    build_prompt,
    detector_postprocess,
    detector_preprocess,
    detector_resize_shape,
    nms,
)
from pgg.perception.reid_net import ReidConfig, ReidNet, l2_normalize, reid_crops
from pgg.perception.runners import ModelError, Runner, RunnerConfig, load_runner
from pgg.perception.segmenter import (
    SAM_MEAN,
    SAM_STD,
    SamFrame,
    Segmenter,
    SegmenterConfig,
    best_mask,
    mask_centroid,
    sam_box_prompt,
    sam_preprocess,
)
from pgg.perception.stereo_net import (
    STEREO_NORMALIZATIONS,
    StereoNet,
    StereoNetConfig,
    stereo_postprocess,
    stereo_preprocess,
)
from pgg.perception.tokenizer import DEFAULT_CLASSES, WordPieceTokenizer, prompt_phrases
from pgg.perception.transforms import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    as_boxes,
    as_rgb,
    normalize_chw,
)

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


__all__ = [
    "DEFAULT_CLASSES",
    "DETECTOR_CONTRACT",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "MODEL_NAMES",
    "REID_CONTRACT",
    "SAM_DECODER_CONTRACT",
    "SAM_ENCODER_CONTRACT",
    "SAM_MEAN",
    "SAM_STD",
    "STEREO_CONTRACT",
    "STEREO_NORMALIZATIONS",
    "Adapter",
    "AdapterOptions",
    "DetectedBox",
    "Detector",
    "DetectorConfig",
    "ModelContract",
    "ModelFiles",
    "ModelSet",
    "ReidConfig",
    "ReidNet",
    "SamFrame",
    "Segmenter",
    "SegmenterConfig",
    "Shape",
    "StereoNet",
    "StereoNetConfig",
    "TensorContract",
    "TextPrompt",
    "as_boxes",
    "as_rgb",
    "best_mask",
    "box_iou",
    "build_prompt",
    "check_contract",
    "detector_postprocess",
    "detector_preprocess",
    "detector_resize_shape",
    "l2_normalize",
    "load_model",
    "mask_centroid",
    "nms",
    "normalize_chw",
    "open_runner",
    "prompt_phrases",
    "reid_crops",
    "sam_box_prompt",
    "sam_preprocess",
    "stereo_postprocess",
    "stereo_preprocess",
]
