"""The gRPC path under generated windows: bodies that schemathesis draws from the REST
document (valid and not), converted to protos, sent to a real gRPC server on the
embedded pipeline. No window may end in INTERNAL or UNKNOWN: a bad one is
INVALID_ARGUMENT naming its field, a late one ABORTED, the rest are grounded."""

from __future__ import annotations

import asyncio
import collections
import socket
from typing import Any

import grpc
import schemathesis
from google.protobuf import json_format
from hypothesis import HealthCheck, given, settings

from pgg.pipeline import PipelineConfig, build_pipeline
from services.gateway.app import create_app
from services.gateway.grpc_server import start_grpc_server
from services.gateway.pb import grounding_pb2, grounding_pb2_grpc, window_pb2
from services.gateway.settings import GatewaySettings

EXAMPLES = 200


def _bodies() -> list[dict[str, Any]]:
    schema = schemathesis.openapi.from_asgi(
        "/openapi.json", create_app(GatewaySettings(grpc_port=0)))
    strategy = schema["/v1/windows"]["POST"].as_strategy()
    out: list[dict[str, Any]] = []

    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def collect(case: Any) -> None:
        if isinstance(case.body, dict):
            out.append(case.body)

    collect()
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_generated_windows_never_end_in_an_internal_error() -> None:
    bodies = _bodies()
    codes: collections.Counter[str] = collections.Counter()
    internal: list[str] = []

    async def main() -> None:
        pipeline = build_pipeline(PipelineConfig())
        port = _free_port()
        server = await start_grpc_server(pipeline, port)
        try:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
                stub: Any = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
                for body in bodies:
                    try:
                        message = json_format.ParseDict(body, window_pb2.Window(),
                                                        ignore_unknown_fields=True)
                    except (json_format.ParseError, TypeError, ValueError):
                        codes["not a proto"] += 1  # the REST schema allows more than proto
                        continue
                    try:
                        await stub.GroundWindow(
                            grounding_pb2.GroundWindowRequest(window=message), timeout=30)
                        codes["OK"] += 1
                    except grpc.aio.AioRpcError as exc:
                        codes[exc.code().name] += 1
                        if exc.code() in (grpc.StatusCode.INTERNAL, grpc.StatusCode.UNKNOWN):
                            internal.append(f"{exc.details()}: {str(body)[:300]}")
        finally:
            await server.stop(None)
            await pipeline.close()

    asyncio.run(main())
    assert not internal, internal[:3]
    assert codes["OK"] > 0 and codes["INVALID_ARGUMENT"] > 0, codes  # both kinds were drawn
    assert set(codes) <= {"OK", "INVALID_ARGUMENT", "ABORTED", "not a proto"}, codes
