"""The gateway app's lifespan runs gRPC: the uvicorn factory (``create_app()``, what
Docker, compose and Kubernetes run) serves it on ``PGG_GRPC_PORT`` from start-up to
shutdown; ``pgg serve`` (an ``on_start`` hook) starts it exactly once."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Awaitable, Callable
from typing import Any

import grpc
import pytest
from fastapi import FastAPI
from grpc_health.v1 import health_pb2, health_pb2_grpc

from pgg.serve import _start_grpc
from services.gateway.app import create_app
from services.gateway.grpc_server import SERVICE_NAME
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


def test_pgg_serve_hook_starts_grpc_once(monkeypatch: pytest.MonkeyPatch) -> None:
    # pgg serve passes its own on_start hook (which starts gRPC); the app must not
    # start a second server on the port, even with the port given explicitly.
    app_starts = _no_grpc(monkeypatch)
    port = _free_port()
    settings = GatewaySettings(grpc_port=port, host="127.0.0.1")
    started: list[int] = []

    async def on_start(pipeline: Any) -> Callable[[], Awaitable[None]] | None:
        started.append(port)
        return await _start_grpc(pipeline, port, settings.host)

    async def check() -> None:
        assert await _serving(port)

    _during_lifespan(create_app(settings, on_start=on_start), check)
    assert started == [port] and app_starts == []
    assert not _listening(port)
