"""The gateway app's lifespan runs gRPC: the uvicorn factory (``create_app()``, what
Docker, compose and Kubernetes run) serves it on ``PGG_GRPC_PORT`` from start-up to
shutdown; ``pgg serve`` serves it the same way, its windows counted in ``/metrics``."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Awaitable, Callable
from typing import Any

import grpc
import pytest
from fastapi import FastAPI
from grpc_health.v1 import health_pb2, health_pb2_grpc

from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.serve import serve_app
from pgg.sim.walk import WalkConfig, walk_windows
from services.gateway import grpc_convert
from services.gateway.app import create_app
from services.gateway.grpc_server import SERVICE_NAME
from services.gateway.pb import grounding_pb2, grounding_pb2_grpc
from services.gateway.settings import GatewaySettings


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1.0):
            return True
    except OSError:
        return False


async def _serving(port: int) -> bool:
    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
        stub: Any = health_pb2_grpc.HealthStub(channel)
        reply = await stub.Check(health_pb2.HealthCheckRequest(service=SERVICE_NAME), timeout=5)
        return bool(reply.status == health_pb2.HealthCheckResponse.SERVING)


def _during_lifespan(app: FastAPI, check: Callable[[], Awaitable[None]]) -> None:
    async def main() -> None:
        async with app.router.lifespan_context(app):
            await check()

    asyncio.run(main())


def test_factory_app_serves_grpc_until_shutdown(monkeypatch: pytest.MonkeyPatch) -> None:
    port = _free_port()
    monkeypatch.setenv("PGG_GRPC_PORT", str(port))
    monkeypatch.setenv("PGG_HOST", "127.0.0.1")
    monkeypatch.delenv("PGG_REDIS_URL", raising=False)
    app = create_app()  # exactly what `uvicorn ... --factory` calls

    async def check() -> None:
        assert await _serving(port)

    _during_lifespan(app, check)
    assert not _listening(port)  # stopped with the app


def _no_grpc(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Record (and refuse) any gRPC server the app would start."""
    calls: list[int] = []

    async def refuse(pipeline: Any, port: int, host: str = "", **kw: Any) -> Any:
        calls.append(port)
        raise AssertionError(f"gRPC started on {port}")

    monkeypatch.setattr("services.gateway.app.start_grpc_server", refuse)
    return calls


@pytest.mark.parametrize("env_port", ["0", None])
def test_factory_app_with_grpc_port_0_or_unset_serves_rest_only(
        monkeypatch: pytest.MonkeyPatch, env_port: str | None) -> None:
    # Unset is not the default 50051 here: gateways started side by side (tests,
    # benchmarks) must not fight over one port.
    if env_port is None:
        monkeypatch.delenv("PGG_GRPC_PORT", raising=False)
    else:
        monkeypatch.setenv("PGG_GRPC_PORT", env_port)
    monkeypatch.delenv("PGG_REDIS_URL", raising=False)
    calls = _no_grpc(monkeypatch)
    app = create_app()

    async def check() -> None:
        assert app.state.pipeline is not None

    _during_lifespan(app, check)
    assert calls == []


def test_explicit_settings_serve_grpc_when_the_port_is_given() -> None:
    port = _free_port()

    async def absent() -> None:
        assert not _listening(port)

    async def present() -> None:
        assert await _serving(port)

    _during_lifespan(create_app(GatewaySettings(grpc_port=port, host="127.0.0.1")), present)
    assert not _listening(port)
    _during_lifespan(create_app(GatewaySettings(grpc_port=port), grpc=False), absent)


def test_pgg_serve_serves_grpc_and_counts_its_windows() -> None:
    port = _free_port()
    app = serve_app(GatewaySettings(grpc_port=port, host="127.0.0.1"))
    windows, _ = walk_windows(load_map(BUNDLED_MAP), WalkConfig(n_windows=2))
    far = windows[1].model_copy(update={"frames": [
        f.model_copy(update={"pose": f.pose.model_copy(update={"lat_deg": f.pose.lat_deg + 0.3})})
        for f in windows[1].frames]})  # 33 km north: off the bundled map

    async def check() -> None:
        assert await _serving(port)
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
            stub: Any = grounding_pb2_grpc.GroundingStub(channel)
            for window in (windows[0], windows[0], far):  # applied, duplicate, applied
                await stub.GroundWindow(grounding_pb2.GroundWindowRequest(
                    window=grpc_convert.window_to_proto(window)), timeout=30)
            late = grpc_convert.window_to_proto(windows[0].model_copy(
                update={"window_id": "another", "seq": 0}))
            with pytest.raises(grpc.aio.AioRpcError):
                await stub.GroundWindow(grounding_pb2.GroundWindowRequest(window=late))
        registry = app.state.metrics.registry

        def count(name: str, **labels: str) -> float:
            return registry.get_sample_value(name, labels) or 0.0

        assert count("pgg_windows_total", outcome="applied") == 2
        assert count("pgg_windows_total", outcome="duplicate") == 1
        assert count("pgg_windows_total", outcome="rejected_Conflict") == 1
        mapped = sum(d.label in ("building", "path") for f in far.frames for d in f.detections)
        assert mapped > 0
        assert count("pgg_detections_skipped_total", reason="off_map") == mapped

    _during_lifespan(app, check)
    assert not _listening(port)
