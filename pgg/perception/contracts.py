"""Model contracts: the tensors a learned network must have to fit its adapter.

A :class:`ModelContract` states each network's tensor names, dtypes, ranks and
fixed dims; :func:`check_contract` lists how a loaded runner differs, which is
what :func:`pgg.perception.models.open_runner` refuses a file for. ``_fixed``
and ``_spec`` read an adapter's input sizes from its runner's specs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pgg.perception.runners import ModelError, Runner, TensorSpec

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
