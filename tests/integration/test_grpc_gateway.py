"""A real gRPC server on loopback over the real Pipeline (in-memory store, bundled map).

Every grounded result is compared with the same windows run through an embedded
Pipeline directly (no transport), so the gRPC path adds nothing and loses nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from typing import Any

import grpc
import pytest
from google.protobuf import descriptor_pb2
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from pgg.grounding.window import GroundingConfig
from pgg.osm import BUNDLED_MAP, OsmMap, load_map
from pgg.pipeline import FinalizeResult, LocalGrounding, Pipeline
from pgg.schemas import GroundedResult, Window
from pgg.sim.walk import WalkConfig, walk_windows
from pgg.state import MemoryStore, RecordingKey
from services.gateway import grpc_convert
from services.gateway.grpc_server import SERVICE_NAME, start_grpc_server
from services.gateway.pb import grounding_pb2, grounding_pb2_grpc

N_WINDOWS = 4


@pytest.fixture(scope="module")
def vaduz_map() -> OsmMap:
    return load_map(BUNDLED_MAP)


@pytest.fixture(scope="module")
def windows(vaduz_map: OsmMap) -> list[Window]:
    walk, _ = walk_windows(vaduz_map, WalkConfig(seed=7, n_windows=N_WINDOWS))
    return walk


def _pipeline(osm_map: OsmMap) -> Pipeline:
    config = GroundingConfig()
    return Pipeline(MemoryStore(), LocalGrounding(osm_map, config), config=config)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def _server(osm_map: OsmMap) -> AsyncIterator[grpc.aio.Channel]:
    port = _free_port()
    pipeline = _pipeline(osm_map)
    server = await start_grpc_server(pipeline, port)
    try:
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
            yield channel
    finally:
        await server.stop(None)
        await pipeline.close()


def _run(osm_map: OsmMap, test: Callable[[grpc.aio.Channel], Awaitable[None]]) -> None:
    async def main() -> None:
        async with _server(osm_map) as channel:
            await test(channel)

    asyncio.run(main())


async def _embedded(osm_map: OsmMap, windows: Sequence[Window],
                    ) -> tuple[list[GroundedResult], FinalizeResult]:
    pipeline = _pipeline(osm_map)
    try:
        results = [await pipeline.process(w) for w in windows]
        final = await pipeline.finalize(RecordingKey(windows[0].robot_id,
                                                     windows[0].recording_id))
        return results, final
    finally:
        await pipeline.close()


def _same(a: GroundedResult, b: GroundedResult) -> None:
    """Equal but for the wall-clock timings."""
    assert a.model_dump(exclude={"timings_ms"}) == b.model_dump(exclude={"timings_ms"})
    assert set(a.timings_ms) == set(b.timings_ms)


def _request(window: Window) -> grounding_pb2.GroundWindowRequest:
    return grounding_pb2.GroundWindowRequest(window=grpc_convert.window_to_proto(window))


def test_unary_ground_window_matches_embedded(vaduz_map: OsmMap, windows: list[Window]) -> None:
    async def test(channel: grpc.aio.Channel) -> None:
        stub: Any = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
        expected, _ = await _embedded(vaduz_map, windows[:2])
        for window, want in zip(windows[:2], expected, strict=True):
            got = grpc_convert.result_from_proto(await stub.GroundWindow(_request(window)))
            _same(got, want)
        assert any(f.kind == "building" and f.osm_id for f in expected[0].facts)
        # a retry of an applied window gets the stored result back (exactly once)
        call = stub.GroundWindow(_request(windows[1]))
        again = grpc_convert.result_from_proto(await call)
        _same(again, expected[1])
        assert again.timings_ms == got.timings_ms
        assert dict(await call.initial_metadata())["pgg-duplicate"] == "true"

    _run(vaduz_map, test)


def test_stream_with_a_bad_window_carries_on(vaduz_map: OsmMap, windows: list[Window]) -> None:
    invalid = grpc_convert.window_to_proto(windows[1])
    invalid.window_id = "bad"
    invalid.frames[0].pose.lat_deg = 123.0
    late = grpc_convert.window_to_proto(windows[0])
    late.window_id = "late-copy-of-0"
    sent: list[grounding_pb2.GroundWindowRequest] = [
        _request(windows[0]), _request(windows[1]),
        grounding_pb2.GroundWindowRequest(window=invalid),  # invalid input
        _request(windows[2]),
        grounding_pb2.GroundWindowRequest(window=late),     # seq already passed
        _request(windows[2]),                               # duplicate: stored result
        _request(windows[3]),
    ]

    async def test(channel: grpc.aio.Channel) -> None:
        stub: Any = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
        expected, final = await _embedded(vaduz_map, windows)

        async def requests() -> AsyncIterator[grounding_pb2.GroundWindowRequest]:
            for request in sent:
                yield request

        replies = [r async for r in stub.StreamWindows(requests())]
        assert [r.window_id for r in replies] == [r.window.window_id for r in sent]
        assert [r.WhichOneof("payload") for r in replies] == [
            "result", "result", "error", "result", "error", "result", "result"]
        assert (replies[2].error.code, replies[2].error.field) == (
            "INVALID_ARGUMENT", "frames[0].pose.lat_deg")
        assert replies[4].error.code == "ABORTED"
        assert "late windows are rejected" in replies[4].error.message
        got = [grpc_convert.result_from_proto(r.result) for r in replies
               if r.HasField("result")]
        for g, want in zip(got, [expected[0], expected[1], expected[2], expected[2],
                                 expected[3]], strict=True):
            _same(g, want)

        reply = await stub.Finalize(grounding_pb2.FinalizeRequest(
            robot_id=windows[0].robot_id, recording_id=windows[0].recording_id))
        assert grpc_convert.finalize_from_proto(reply) == final
        assert final.windows_applied == N_WINDOWS and final.speeds and final.matches

    _run(vaduz_map, test)


def test_finalize_of_an_unknown_recording_is_not_found(vaduz_map: OsmMap) -> None:
    async def test(channel: grpc.aio.Channel) -> None:
        stub: Any = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await stub.Finalize(grounding_pb2.FinalizeRequest(robot_id="r", recording_id="none"))
        assert err.value.code() == grpc.StatusCode.NOT_FOUND
        assert "r/none" in err.value.details()

    _run(vaduz_map, test)


def test_over_the_frame_limit_is_invalid_argument(vaduz_map: OsmMap,
                                                  windows: list[Window]) -> None:
    window = windows[0].model_copy(update={"frames": windows[0].frames * 134})  # > 2000 frames

    async def test(channel: grpc.aio.Channel) -> None:
        stub: Any = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await stub.GroundWindow(_request(window))
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "frames" in err.value.details()

    _run(vaduz_map, test)


@pytest.mark.parametrize(("ids", "field"), [
    ({"robot_id": ".."}, "robot_id"), ({"recording_id": "."}, "recording_id"),
    ({"robot_id": "a\x9bb"}, "robot_id")])
def test_an_id_the_rest_routes_cannot_name_is_invalid_argument(
        vaduz_map: OsmMap, windows: list[Window], ids: dict[str, str], field: str) -> None:
    """As over REST: dot segments and C1 control characters name no recording."""
    window = windows[0].model_copy(update=ids)

    async def test(channel: grpc.aio.Channel) -> None:
        stub: Any = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await stub.GroundWindow(_request(window))
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert err.value.details().startswith(f"{field}: must not ")
        assert dict(err.value.trailing_metadata() or ())["pgg-error-field"] == field

    _run(vaduz_map, test)


@pytest.mark.parametrize(("service", "status"), [
    ("", health_pb2.HealthCheckResponse.SERVING),
    (SERVICE_NAME, health_pb2.HealthCheckResponse.SERVING)])
def test_health_is_serving(vaduz_map: OsmMap, service: str, status: int) -> None:
    async def test(channel: grpc.aio.Channel) -> None:
        stub: Any = health_pb2_grpc.HealthStub(channel)
        reply = await stub.Check(health_pb2.HealthCheckRequest(service=service))
        assert reply.status == status
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await stub.Check(health_pb2.HealthCheckRequest(service="no.such.Service"))
        assert err.value.code() == grpc.StatusCode.NOT_FOUND

    _run(vaduz_map, test)


def test_reflection_lists_and_describes_the_service(vaduz_map: OsmMap) -> None:
    async def test(channel: grpc.aio.Channel) -> None:
        stub: Any = reflection_pb2_grpc.ServerReflectionStub(channel)
        call = stub.ServerReflectionInfo()
        await call.write(reflection_pb2.ServerReflectionRequest(list_services=""))
        listed = await call.read()
        names = {s.name for s in listed.list_services_response.service}
        assert {SERVICE_NAME, "grpc.health.v1.Health"} <= names
        await call.write(reflection_pb2.ServerReflectionRequest(
            file_containing_symbol=SERVICE_NAME))
        described = await call.read()
        await call.done_writing()
        files = [descriptor_pb2.FileDescriptorProto.FromString(raw)
                 for raw in described.file_descriptor_response.file_descriptor_proto]
        by_name = {f.name: f for f in files}
        service = by_name["pgg/v1/grounding.proto"].service[0]
        assert [m.name for m in service.method] == ["GroundWindow", "StreamWindows", "Finalize"]
        stream = service.method[1]
        assert stream.client_streaming and stream.server_streaming

    _run(vaduz_map, test)
