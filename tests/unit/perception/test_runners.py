"""Runners: provider choice, config checks, ONNX and torch runs against torch's own forward."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

torch = pytest.importorskip("torch")

from pgg.errors import InvalidInput, NotFound  # noqa: E402
from pgg.perception.runners import (  # noqa: E402
    ModelError,
    OnnxRunner,
    RunnerConfig,
    TensorSpec,
    TorchRunner,
    load_runner,
    resolve_providers,
    run_with_binding,
    validate_feeds,
)
from tests.unit.perception.tiny_models import TinyReid, TinyStereo, export_reid, export_stereo  # noqa: E402

CPU = "CPUExecutionProvider"
CUDA = "CUDAExecutionProvider"
TRT = "TensorrtExecutionProvider"
REID_IN = [TensorSpec("images", ("N", 3, 256, 128), np.dtype(np.float32))]
REID_OUT = [TensorSpec("features", ("N", "D"), np.dtype(np.float32))]
STEREO_IN = [TensorSpec(n, (1, 3, "H", "W"), np.dtype(np.float32)) for n in ("left", "right")]
STEREO_OUT = [TensorSpec("disparity", (1, 1, "H", "W"), np.dtype(np.float32))]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """ONNX, TorchScript and torch.export files of the tiny re-ID and stereo nets."""
    d = tmp_path_factory.mktemp("runners")
    torch.manual_seed(0)
    reid = TinyReid().eval()
    stereo = TinyStereo().eval()
    with warnings.catch_warnings():  # torch.jit.script announces its deprecation
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(stereo).save(str(d / "stereo.ts"))
    n = torch.export.Dim("N", min=1, max=64)
    program = torch.export.export(reid, (torch.zeros(2, 3, 256, 128),),
                                  dynamic_shapes={"images": {0: n}})
    torch.export.save(program, str(d / "reid.pt2"))
    torch.save(reid.state_dict(), d / "reid_weights.pt")
    return {"reid": export_reid(d / "reid.onnx"), "stereo": export_stereo(d / "stereo.onnx"),
            "stereo_ts": d / "stereo.ts", "reid_pt2": d / "reid.pt2", "dir": d}


def _reference_reid(x: np.ndarray) -> np.ndarray:
    torch.manual_seed(0)  # export_reid seeds 0 before building the same net
    with torch.inference_mode():
        return np.asarray(TinyReid().eval()(torch.from_numpy(x)).numpy())


@pytest.mark.parametrize(("requested", "available", "expected"), [
    ("auto", [CPU], [CPU]),
    ("auto", [CUDA, CPU], [CUDA, CPU]),
    ("auto", [TRT, CUDA, CPU], [CUDA, CPU]),       # TensorRT only when named
    ((TRT, CPU), [TRT, CUDA, CPU], [TRT, CPU]),
    ((CPU,), ["AzureExecutionProvider", CPU], [CPU]),
])
def test_resolve_providers(requested: str | tuple[str, ...], available: list[str],
                           expected: list[str]) -> None:
    assert resolve_providers(requested, available) == expected


def test_unknown_provider_is_named_with_the_available_ones() -> None:
    with pytest.raises(InvalidInput) as err:
        resolve_providers(("CUDAExecutionProvider", "FooProvider"), [CPU])
    assert err.value.field == "providers"
    assert "CUDAExecutionProvider, FooProvider" in err.value.reason
    assert f"available: {CPU}" in err.value.reason
    with pytest.raises(InvalidInput, match="empty"):
        resolve_providers((), [CPU])


@pytest.mark.parametrize(("kwargs", "field", "needle"), [
    ({"graph_optimization": "max"}, "graph_optimization", "valid: all, extended, basic, disable"),
    ({"providers": "gpu"}, "providers", "'gpu'"),
    ({"intra_op_threads": -1}, "intra_op_threads", ">= 0"),
    ({"torch_device": "tpu"}, "torch_device", "valid: auto, cpu, cuda"),
])
def test_runner_config_rejects(kwargs: dict[str, object], field: str, needle: str) -> None:
    with pytest.raises(InvalidInput) as err:
        RunnerConfig(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == field
    assert needle in err.value.reason


def test_runner_config_stores_a_provider_list_as_a_tuple() -> None:
    cfg = RunnerConfig(providers=[CPU])  # type: ignore[arg-type]
    assert cfg.providers == (CPU,)
    hash(cfg)


def test_onnx_runner_specs_providers_and_output(files: dict[str, Path]) -> None:
    runner = OnnxRunner(files["reid"], RunnerConfig(intra_op_threads=1))
    assert [s.describe() for s in runner.inputs] == ["images float32 [N,3,256,128]"]
    assert [s.describe() for s in runner.outputs] == ["features float32 [N,16]"]
    assert runner.providers == [CPU]
    assert not runner.uses_io_binding  # CPU: plain session.run even with io_binding=True
    x = np.random.default_rng(0).normal(size=(3, 3, 256, 128)).astype(np.float32)
    out = runner.run({"images": x})
    assert list(out) == ["features"]
    np.testing.assert_allclose(out["features"], _reference_reid(x), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("level", ["all", "extended", "basic", "disable"])
def test_graph_optimization_levels_agree(files: dict[str, Path], level: str) -> None:
    x = np.ones((1, 3, 256, 128), np.float32)
    out = OnnxRunner(files["reid"], RunnerConfig(graph_optimization=level)).run({"images": x})
    np.testing.assert_allclose(out["features"], _reference_reid(x), rtol=1e-4, atol=1e-5)


def test_io_binding_path_matches_plain_run(files: dict[str, Path]) -> None:
    runner = OnnxRunner(files["reid"])
    x = np.random.default_rng(1).normal(size=(2, 3, 256, 128)).astype(np.float32)
    bound = run_with_binding(runner.session, {"images": x}, ["features"], "cpu")
    np.testing.assert_allclose(bound["features"], runner.run({"images": x})["features"],
                               rtol=1e-6)


@pytest.mark.parametrize(("feeds", "field", "needle"), [
    ({}, "feeds.images", "missing; expected images float32 [N,3,256,128]"),
    ({"images": np.zeros((1, 3, 256, 128), np.float64)}, "feeds.images", "dtype float64"),
    ({"images": np.zeros((3, 256, 128), np.float32)}, "feeds.images", "rank 3"),
    ({"images": np.zeros((1, 3, 128, 128), np.float32)}, "feeds.images", "axis 2 is 128"),
    ({"images": np.zeros((1, 3, 256, 128), np.float32), "extra": np.zeros(1)}, "feeds.extra",
     "no such input"),
    ({"images": [[1.0]]}, "feeds.images", "numpy array"),
])
def test_feed_checks_name_the_input(feeds: dict[str, object], field: str, needle: str) -> None:
    with pytest.raises(InvalidInput) as err:
        validate_feeds(REID_IN, feeds)  # type: ignore[arg-type]
    assert err.value.field == field
    assert needle in err.value.reason


def test_onnx_run_validates_before_running(files: dict[str, Path]) -> None:
    with pytest.raises(InvalidInput, match=r"feeds\.images: dtype float64"):
        OnnxRunner(files["reid"]).run({"images": np.zeros((1, 3, 256, 128))})


def test_onnx_failure_inside_the_graph_is_a_model_error(files: dict[str, Path]) -> None:
    x = np.zeros((1, 3, 50, 70), np.float32)  # the stereo net needs multiples of 32
    with pytest.raises(ModelError, match=r"stereo\.onnx: run failed"):
        OnnxRunner(files["stereo"]).run({"left": x, "right": x})


def test_missing_and_corrupt_onnx_files(tmp_path: Path) -> None:
    with pytest.raises(NotFound, match=r"nothing\.onnx: model file not found"):
        OnnxRunner(tmp_path / "nothing.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a protobuf")
    with pytest.raises(ModelError, match=r"bad\.onnx: onnxruntime cannot load it"):
        OnnxRunner(bad)


def test_explicit_unavailable_provider_fails_at_load(files: dict[str, Path]) -> None:
    missing = next(p for p in (TRT, CUDA, "ROCMExecutionProvider")
                   if p not in ort.get_available_providers())
    with pytest.raises(InvalidInput, match=missing):
        OnnxRunner(files["reid"], RunnerConfig(providers=(missing,)))


def test_torchscript_runner_matches_module(files: dict[str, Path]) -> None:
    runner = load_runner(files["stereo_ts"], RunnerConfig(torch_device="cpu"),
                         inputs=STEREO_IN, outputs=STEREO_OUT)
    assert isinstance(runner, TorchRunner)
    assert runner.providers == ["torch:cpu"]
    rng = np.random.default_rng(2)
    left = rng.normal(size=(1, 3, 64, 96)).astype(np.float32)
    right = rng.normal(size=(1, 3, 64, 96)).astype(np.float32)
    out = runner.run({"left": left, "right": right})
    np.testing.assert_allclose(out["disparity"], left[:, 0:1], atol=1e-6)
    with pytest.raises(InvalidInput, match=r"feeds\.right: missing"):
        runner.run({"left": left})


def test_exported_program_runner_matches_module(files: dict[str, Path]) -> None:
    runner = load_runner(files["reid_pt2"], inputs=REID_IN, outputs=REID_OUT)
    x = np.random.default_rng(3).normal(size=(5, 3, 256, 128)).astype(np.float32)
    reid = TinyReid().eval()
    reid.load_state_dict(torch.load(files["dir"] / "reid_weights.pt"))
    with torch.inference_mode():
        expected = reid(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(runner.run({"images": x})["features"], expected, rtol=1e-5,
                               atol=1e-6)


def test_torch_output_count_mismatch(files: dict[str, Path]) -> None:
    two = [*REID_OUT, TensorSpec("extra", ("N",), np.dtype(np.float32))]
    runner = TorchRunner(files["reid_pt2"], REID_IN, two)
    with pytest.raises(ModelError, match=r"returned 1 outputs, expected 2 \(features, extra\)"):
        runner.run({"images": np.zeros((1, 3, 256, 128), np.float32)})


def test_torch_load_errors(files: dict[str, Path], tmp_path: Path,
                           monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(NotFound, match=r"gone\.pt2"):
        TorchRunner(tmp_path / "gone.pt2", REID_IN, REID_OUT)
    bad = tmp_path / "bad.ts"
    bad.write_bytes(b"junk")
    with pytest.raises(ModelError, match=r"bad\.ts: torch cannot load it"):
        TorchRunner(bad, REID_IN, REID_OUT)
    if not torch.cuda.is_available():
        with pytest.raises(ModelError, match="sees no GPU"):
            TorchRunner(files["reid_pt2"], REID_IN, REID_OUT, RunnerConfig(torch_device="cuda"))
    monkeypatch.setitem(sys.modules, "torch", None)  # as if the extra were not installed
    with pytest.raises(ModelError, match=r"pip install 'pgg\[torch\]'"):
        TorchRunner(files["reid_pt2"], REID_IN, REID_OUT)


def test_load_runner_dispatch_errors(files: dict[str, Path], tmp_path: Path) -> None:
    assert isinstance(load_runner(files["reid"]), OnnxRunner)
    with pytest.raises(InvalidInput, match="needs input/output specs"):
        load_runner(files["reid_pt2"])
    with pytest.raises(InvalidInput, match=r"unknown model suffix '\.tflite'; valid: \.onnx"):
        load_runner(tmp_path / "m.tflite")
