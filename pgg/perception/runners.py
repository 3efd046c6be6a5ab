"""Model runners: one ``run(feeds) -> outputs`` seam over onnxruntime and torch.

A runner owns a loaded network and nothing else: it knows its input and output
:class:`TensorSpec` s, checks every feed against them (name, dtype, rank, fixed
dims) and returns the outputs by name as numpy arrays. Pre- and postprocessing
live in the adapters (:mod:`pgg.perception.models` names them), so they stay
pure and testable without a network.

* :class:`OnnxRunner` - an ``onnxruntime.InferenceSession``; specs come from
  the ONNX graph. On a GPU provider it runs through IO binding (outputs are
  allocated on the device and copied back once); on CPU plain ``session.run``
  is already zero-copy, so binding would only add overhead.
* :class:`TorchRunner` - TorchScript (``.pt``/``.ts``) or a ``torch.export``
  program (``.pt2``). TorchScript carries no input names, so the specs are
  given by the caller (the model contract). torch is an optional extra and is
  imported only here, lazily.

Errors: a missing file is :class:`pgg.errors.NotFound`; a file that exists but
cannot be used (corrupt, backend missing, off-contract outputs) is
:class:`ModelError`; a bad feed or configuration value is
:class:`pgg.errors.InvalidInput`.
"""

from __future__ import annotations

import warnings
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import onnxruntime as ort
from onnxruntime.capi import onnxruntime_pybind11_state as _ort_state

from pgg.errors import InvalidInput, NotFound, PggError

Array = npt.NDArray[Any]
Dim = int | str | None
"""One tensor dimension: a fixed size, or a symbolic name / None when free."""

#: Graph optimization levels by name (onnxruntime ``GraphOptimizationLevel``).
GRAPH_OPTIMIZATIONS: dict[str, ort.GraphOptimizationLevel] = {
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
}

#: Providers that hold tensors in GPU memory, with the IO-binding device name.
GPU_PROVIDERS: dict[str, str] = {
    "TensorrtExecutionProvider": "cuda",
    "CUDAExecutionProvider": "cuda",
}

TORCH_DEVICES = ("auto", "cpu", "cuda")
ONNX_SUFFIXES = (".onnx",)
TORCH_SUFFIXES = (".pt", ".ts", ".pt2")

_ORT_TYPES: dict[str, type[np.generic]] = {
    "tensor(float)": np.float32, "tensor(float16)": np.float16, "tensor(double)": np.float64,
    "tensor(int64)": np.int64, "tensor(int32)": np.int32, "tensor(int16)": np.int16,
    "tensor(int8)": np.int8, "tensor(uint8)": np.uint8, "tensor(bool)": np.bool_,
}
_ORT_ERRORS: tuple[type[Exception], ...] = tuple(
    getattr(_ort_state, n) for n in ("Fail", "InvalidArgument", "InvalidProtobuf", "NoSuchFile",
                                     "NoModel", "InvalidGraph", "RuntimeException",
                                     "NotImplemented", "EPFail")
    if isinstance(getattr(_ort_state, n, None), type))


class ModelError(PggError):
    """A model file exists but cannot be used: unreadable, off-contract, or backend missing.

    A start-up error: the message names the file and, where a contract was
    broken, what was expected and what the file has.
    """

    title = "model unusable"


@dataclass(frozen=True)
class TensorSpec:
    """Name, shape and dtype of one model input or output.

    Attributes:
        name: the tensor's name in the graph (or in the contract, for torch).
        shape: one entry per axis: an int when fixed, a symbolic name (str) or
            None when free.
        dtype: numpy dtype of the tensor.
    """

    name: str
    shape: tuple[Dim, ...]
    dtype: np.dtype[Any]

    def describe(self) -> str:
        """``name dtype [d0,d1,...]`` with ``?`` for unnamed free dims."""
        dims = ",".join("?" if d is None else str(d) for d in self.shape)
        return f"{self.name} {self.dtype.name} [{dims}]"


@dataclass(frozen=True)
class RunnerConfig:
    """How runners are built.

    Attributes:
        providers: ``"auto"`` picks ``CUDAExecutionProvider`` (then CPU) when
            this onnxruntime build has it, else CPU. TensorRT is used only when
            listed explicitly: it builds an engine per new input shape (minutes,
            and again for every new prompt length of the detector). An explicit
            tuple is passed to onnxruntime in order; unknown names are an error.
        intra_op_threads: threads inside one operator; 0 lets onnxruntime choose
            (all physical cores). Lower it when several models share a host.
        inter_op_threads: threads across independent operators; 0 = default.
        graph_optimization: ``all`` (fastest, slow start for big graphs),
            ``extended``, ``basic`` or ``disable`` (debugging).
        io_binding: run through IO binding when the session's first provider is
            a GPU one (saves a device-to-host round trip per output). Ignored on
            CPU, where it only adds overhead.
        device_id: GPU index for the CUDA/TensorRT providers and torch.
        torch_device: ``auto`` (CUDA when torch sees one), ``cpu`` or ``cuda``
            (an error when torch has no CUDA).
    """

    providers: str | tuple[str, ...] = "auto"
    intra_op_threads: int = 0
    inter_op_threads: int = 0
    graph_optimization: str = "all"
    io_binding: bool = True
    device_id: int = 0
    torch_device: str = "auto"

    def __post_init__(self) -> None:
        """Validate names and counts; a list of providers is stored as a tuple."""
        if isinstance(self.providers, list):
            object.__setattr__(self, "providers", tuple(self.providers))
        if isinstance(self.providers, str) and self.providers != "auto":
            raise InvalidInput("providers", f"'auto' or a list of provider names, got "
                                            f"{self.providers!r}")
        if self.graph_optimization not in GRAPH_OPTIMIZATIONS:
            raise InvalidInput("graph_optimization", f"unknown {self.graph_optimization!r}; "
                               f"valid: {', '.join(GRAPH_OPTIMIZATIONS)}")
        if self.torch_device not in TORCH_DEVICES:
            raise InvalidInput("torch_device", f"unknown {self.torch_device!r}; "
                               f"valid: {', '.join(TORCH_DEVICES)}")
        for name in ("intra_op_threads", "inter_op_threads", "device_id"):
            if getattr(self, name) < 0:
                raise InvalidInput(name, f"must be >= 0, got {getattr(self, name)}")


class Runner(Protocol):
    """What the model adapters need from a backend."""

    @property
    def inputs(self) -> list[TensorSpec]:
        """Input specs in the order the network takes them."""
        ...

    @property
    def outputs(self) -> list[TensorSpec]:
        """Output specs in the order the network returns them."""
        ...

    @property
    def providers(self) -> list[str]:
        """Execution providers (onnxruntime) or ``torch:<device>`` in use."""
        ...

    def run(self, feeds: Mapping[str, Array]) -> dict[str, Array]:
        """Run once; ``feeds`` by input name; outputs by name."""
        ...


def resolve_providers(requested: str | Sequence[str], available: Sequence[str]) -> list[str]:
    """The onnxruntime provider list for ``requested`` given this build's ``available`` ones.

    Raises:
        InvalidInput: an explicit name this build does not have (the message
            lists the available ones) or an empty list.
    """
    if isinstance(requested, str):
        if requested != "auto":
            raise InvalidInput("providers", f"'auto' or a list, got {requested!r}")
        gpu = [p for p in ("CUDAExecutionProvider",) if p in available]
        return [*gpu, "CPUExecutionProvider"]
    chosen = list(requested)
    if not chosen:
        raise InvalidInput("providers", "empty list; use 'auto' or name at least one")
    unknown = [p for p in chosen if p not in available]
    if unknown:
        raise InvalidInput("providers", f"not available in this onnxruntime build: "
                           f"{', '.join(unknown)}; available: {', '.join(available)}")
    return chosen


def validate_feeds(specs: Sequence[TensorSpec], feeds: Mapping[str, Array]) -> None:
    """Check ``feeds`` against ``specs``: every name present, no extra, dtype, rank, fixed dims.

    Raises:
        InvalidInput: field ``feeds.<name>`` for the first offending input.
    """
    names = {s.name for s in specs}
    extra = sorted(set(feeds) - names)
    if extra:
        raise InvalidInput(f"feeds.{extra[0]}", f"the model has no such input; inputs: "
                           f"{', '.join(s.describe() for s in specs)}")
    for spec in specs:
        if spec.name not in feeds:
            raise InvalidInput(f"feeds.{spec.name}", f"missing; expected {spec.describe()}")
        arr = feeds[spec.name]
        if not isinstance(arr, np.ndarray):
            raise InvalidInput(f"feeds.{spec.name}", f"expected a numpy array, got "
                               f"{type(arr).__name__}")
        if arr.dtype != spec.dtype:
            raise InvalidInput(f"feeds.{spec.name}", f"dtype {arr.dtype.name}, expected "
                               f"{spec.describe()}")
        if arr.ndim != len(spec.shape):
            raise InvalidInput(f"feeds.{spec.name}", f"rank {arr.ndim} (shape "
                               f"{list(arr.shape)}), expected {spec.describe()}")
        for axis, (got, want) in enumerate(zip(arr.shape, spec.shape, strict=True)):
            if isinstance(want, int) and got != want:
                raise InvalidInput(f"feeds.{spec.name}", f"axis {axis} is {got}, expected "
                                   f"{spec.describe()}")


def run_with_binding(session: ort.InferenceSession, feeds: Mapping[str, Array],
                     output_names: Sequence[str], device: str, device_id: int = 0
                     ) -> dict[str, Array]:
    """One ``session`` run through IO binding, outputs allocated on ``device`` (cuda or cpu).

    Inputs are copied to the device once by onnxruntime; outputs are copied back
    to host memory after the run.
    """
    binding = session.io_binding()
    for name, arr in feeds.items():
        binding.bind_cpu_input(name, np.ascontiguousarray(arr))
    for name in output_names:
        binding.bind_output(name, device, device_id)
    session.run_with_iobinding(binding)
    values = binding.copy_outputs_to_cpu()
    return {name: np.asarray(v) for name, v in zip(output_names, values, strict=True)}


def _ort_spec(arg: Any) -> TensorSpec:
    """The TensorSpec of an onnxruntime ``NodeArg``."""
    if arg.type not in _ORT_TYPES:
        raise ModelError(f"tensor {arg.name!r} has unsupported type {arg.type}")
    shape = tuple(d if isinstance(d, int | str) else None for d in arg.shape)
    return TensorSpec(arg.name, shape, np.dtype(_ORT_TYPES[arg.type]))


def _require_file(path: Path) -> None:
    """NotFound naming ``path`` unless it is a file."""
    if not path.is_file():
        raise NotFound(f"{path}: model file not found")


class OnnxRunner:
    """An onnxruntime session behind the :class:`Runner` interface.

    Args:
        path: the ``.onnx`` file.
        config: providers, threads, optimization level, IO binding.

    Raises:
        NotFound: ``path`` does not exist.
        ModelError: onnxruntime cannot load it.
        InvalidInput: a provider this build does not have.
    """

    def __init__(self, path: str | Path, config: RunnerConfig | None = None) -> None:
        self.path = Path(path)
        self.config = config or RunnerConfig()
        _require_file(self.path)
        providers = resolve_providers(self.config.providers, ort.get_available_providers())
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.config.intra_op_threads
        options.inter_op_num_threads = self.config.inter_op_threads
        options.graph_optimization_level = GRAPH_OPTIMIZATIONS[self.config.graph_optimization]
        provider_options = [
            {"device_id": str(self.config.device_id)} if p in GPU_PROVIDERS else {}
            for p in providers]
        try:
            self.session = ort.InferenceSession(str(self.path), options, providers=providers,
                                                provider_options=provider_options)
            self._inputs = [_ort_spec(a) for a in self.session.get_inputs()]
            self._outputs = [_ort_spec(a) for a in self.session.get_outputs()]
        except ModelError as exc:
            raise ModelError(f"{self.path}: {exc.message}") from exc
        except _ORT_ERRORS as exc:
            raise ModelError(f"{self.path}: onnxruntime cannot load it: {exc}") from exc
        first = self.session.get_providers()[0]
        self._bind_device = (GPU_PROVIDERS.get(first) if self.config.io_binding else None)

    @property
    def inputs(self) -> list[TensorSpec]:
        """Input specs from the ONNX graph (symbolic dims as str or None)."""
        return list(self._inputs)

    @property
    def outputs(self) -> list[TensorSpec]:
        """Output specs from the ONNX graph."""
        return list(self._outputs)

    @property
    def providers(self) -> list[str]:
        """The providers the session actually uses, first = preferred."""
        return list(self.session.get_providers())

    @property
    def uses_io_binding(self) -> bool:
        """True when runs go through IO binding (GPU first provider and ``io_binding``)."""
        return self._bind_device is not None

    def run(self, feeds: Mapping[str, Array]) -> dict[str, Array]:
        """Validate ``feeds`` against :attr:`inputs`, run once, return outputs by name.

        Raises:
            InvalidInput: a missing, extra or mis-typed / mis-shaped feed.
            ModelError: onnxruntime fails inside the graph (e.g. a free dim the
                network cannot take).
        """
        validate_feeds(self._inputs, feeds)
        names = [o.name for o in self._outputs]
        try:
            if self._bind_device is not None:
                return run_with_binding(self.session, feeds, names, self._bind_device,
                                        self.config.device_id)
            values = self.session.run(names, dict(feeds))
        except _ORT_ERRORS as exc:
            raise ModelError(f"{self.path}: run failed: {exc}") from exc
        return {name: np.asarray(v) for name, v in zip(names, values, strict=True)}


class TorchRunner:
    """A TorchScript or ``torch.export`` model behind the :class:`Runner` interface.

    Args:
        path: ``.pt``/``.ts`` (TorchScript, ``torch.jit.load``) or ``.pt2``
            (``torch.export.load(path).module()``).
        inputs: input specs in the order the module's ``forward`` takes them
            (from the model contract: TorchScript carries no names).
        outputs: output names in the order the module returns them (a tensor,
            a tuple/list, or a dict keyed by these names).
        config: ``torch_device`` and ``device_id`` are used.

    Raises:
        NotFound: ``path`` does not exist.
        ModelError: torch is not installed, the file cannot be loaded, or CUDA
            was asked for and torch has none.
    """

    def __init__(self, path: str | Path, inputs: Sequence[TensorSpec],
                 outputs: Sequence[TensorSpec], config: RunnerConfig | None = None) -> None:
        self.path = Path(path)
        self.config = config or RunnerConfig()
        _require_file(self.path)
        try:
            import torch
        except ImportError as exc:
            raise ModelError(f"{self.path}: a torch model needs torch; install the extra: "
                             f"pip install 'pgg[torch]'") from exc
        self._torch = torch
        cuda = torch.cuda.is_available()
        if self.config.torch_device == "cuda" and not cuda:
            raise ModelError(f"{self.path}: torch_device 'cuda' asked for but torch sees no GPU")
        self.device = (f"cuda:{self.config.device_id}"
                       if self.config.torch_device != "cpu" and cuda else "cpu")
        try:
            if self.path.suffix == ".pt2":
                program = torch.export.load(str(self.path))  # type: ignore[no-untyped-call]
                module = program.module().to(self.device)
            else:
                with warnings.catch_warnings():  # TorchScript is deprecated, still supported
                    warnings.simplefilter("ignore", DeprecationWarning)
                    module = torch.jit.load(  # type: ignore[no-untyped-call]
                        str(self.path), map_location=self.device)
                module.eval()
        except (RuntimeError, ValueError, OSError, KeyError, zipfile.BadZipFile) as exc:
            raise ModelError(f"{self.path}: torch cannot load it: {exc}") from exc
        self.module = module
        self._inputs = list(inputs)
        self._outputs = list(outputs)

    @property
    def inputs(self) -> list[TensorSpec]:
        """Input specs as given by the contract."""
        return list(self._inputs)

    @property
    def outputs(self) -> list[TensorSpec]:
        """Output specs as given by the contract."""
        return list(self._outputs)

    @property
    def providers(self) -> list[str]:
        """``["torch:<device>"]``."""
        return [f"torch:{self.device}"]

    def run(self, feeds: Mapping[str, Array]) -> dict[str, Array]:
        """Validate ``feeds``, call the module with them in spec order, return outputs by name.

        Raises:
            InvalidInput: a missing, extra or mis-typed / mis-shaped feed.
            ModelError: the module fails or returns a different number of outputs.
        """
        validate_feeds(self._inputs, feeds)
        torch = self._torch
        args = [torch.from_numpy(np.ascontiguousarray(feeds[s.name])).to(self.device)
                for s in self._inputs]
        try:
            with torch.inference_mode():
                result = self.module(*args)
        except RuntimeError as exc:
            raise ModelError(f"{self.path}: run failed: {exc}") from exc
        names = [o.name for o in self._outputs]
        if isinstance(result, Mapping):
            missing = [n for n in names if n not in result]
            if missing:
                raise ModelError(f"{self.path}: output dict lacks {', '.join(missing)}")
            values = [result[n] for n in names]
        else:
            values = list(result) if isinstance(result, tuple | list) else [result]
        if len(values) != len(names):
            raise ModelError(f"{self.path}: returned {len(values)} outputs, expected "
                             f"{len(names)} ({', '.join(names)})")
        return {n: v.detach().cpu().numpy() for n, v in zip(names, values, strict=True)}


def load_runner(path: str | Path, config: RunnerConfig | None = None, *,
                inputs: Sequence[TensorSpec] | None = None,
                outputs: Sequence[TensorSpec] | None = None) -> OnnxRunner | TorchRunner:
    """The runner for ``path`` by suffix: ``.onnx`` -> ONNX; ``.pt``/``.ts``/``.pt2`` -> torch.

    ``inputs``/``outputs`` are required for torch files (TorchScript has no
    names) and ignored for ONNX, whose graph carries its own specs.

    Raises:
        InvalidInput: an unknown suffix, or a torch file without specs.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in ONNX_SUFFIXES:
        return OnnxRunner(path, config)
    if suffix in TORCH_SUFFIXES:
        if inputs is None or outputs is None:
            raise InvalidInput("path", f"{path}: a torch model needs input/output specs")
        return TorchRunner(path, inputs, outputs, config)
    raise InvalidInput("path", f"{path}: unknown model suffix {suffix!r}; valid: "
                       f"{', '.join(ONNX_SUFFIXES + TORCH_SUFFIXES)}")
