"""The gRPC service over a fake pipeline: status codes, details, streams that survive errors."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from pgg.errors import Conflict, InvalidInput, NotFound, PggError, UpstreamUnavailable
from pgg.pipeline import FinalizeResult, Submitted
from pgg.schemas import Fact, GroundedResult, Window
from pgg.state import RecordingKey
from services.gateway import grpc_convert
from services.gateway.grpc_server import _address, start_grpc_server
from services.gateway.pb import grounding_pb2, grounding_pb2_grpc, window_pb2

FAILURES: dict[str, PggError | Exception] = {
    "late": Conflict("window seq 1 is not after the last applied seq 4; late windows are rejected"),
    "down": UpstreamUnavailable("state store: connection refused"),
    "bad-geometry": InvalidInput("frames[0].detections[0].bbox_xyxy_px", "outside the image"),
    "crash": RuntimeError("secret internals"),
    "too-long": InvalidInput("frames", "3 frames exceed the limit PGG_MAX_FRAMES=2",
                             limit="PGG_MAX_FRAMES"),
}
"""window_id -> what the fake pipeline raises for it."""


class FakePipeline:
    """Grounds by echoing; raises what :data:`FAILURES` names for a window_id."""

    def __init__(self) -> None:
        self.seen: list[str] = []

    async def submit(self, window: Window) -> Submitted:
        repeated = window.window_id in self.seen
        self.seen.append(window.window_id)
        if window.window_id in FAILURES:
            raise FAILURES[window.window_id]
        result = GroundedResult(
            window_id=window.window_id, description=f"{len(window.frames)} frames",
            facts=[Fact(kind="count", track_id="frames", n_observations=len(window.frames))],
            counts={"frames": len(window.frames)}, timings_ms={"total": 0.5})
        return Submitted(result.model_dump_json().encode(), duplicate=repeated)

    async def finalize(self, key: RecordingKey) -> FinalizeResult:
        if key.recording_id == "unknown":
            raise NotFound(f"recording {key.robot_id}/{key.recording_id} has no stored state")
        if key.recording_id == "crash":
            raise RuntimeError("secret internals")
        return FinalizeResult(robot_id=key.robot_id, recording_id=key.recording_id,
                              windows_applied=3, speeds=[], matches=[])


class HeldPipeline(FakePipeline):
    """A FakePipeline whose window "held" waits inside until ``gate`` is set."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = asyncio.Event()
        self.holding = False

    async def submit(self, window: Window) -> Submitted:
        if window.window_id == "held":
            self.holding = True
            await self.gate.wait()
        return await super().submit(window)

    async def hold(self, stub: Any) -> asyncio.Future[Any]:
        """Send window "held" as a unary call and wait until it is inside (<= 5 s)."""
        call = asyncio.ensure_future(stub.GroundWindow(
            grounding_pb2.GroundWindowRequest(window=_window("held"))))
        for _ in range(500):
            if self.holding:
                break
            await asyncio.sleep(0.01)
        assert self.holding
        return call


def _window(window_id: str, seq: int = 0, lat_deg: float = 47.14) -> window_pb2.Window:
    return window_pb2.Window(
        robot_id="r1", recording_id="rec", window_id=window_id, seq=seq, t_start_s=0.0,
        t_end_s=1.0, camera={"width_px": 640, "height_px": 480, "fx_px": 500.0, "fy_px": 500.0,
                             "cx_px": 320.0, "cy_px": 240.0},
        frames=[{"t_s": 0.5, "pose": {"lat_deg": lat_deg, "lon_deg": 9.52}}])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


Stub = Any  # grounding_pb2_grpc.GroundingStub (generated, untyped)


@contextlib.asynccontextmanager
async def _serving(pipeline: Any) -> AsyncIterator[Stub]:
    port = _free_port()
    server = await start_grpc_server(pipeline, port)
    try:
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
            yield grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
    finally:
        await server.stop(None)


def _run(test: Callable[[Stub, FakePipeline], Awaitable[None]]) -> FakePipeline:
    pipeline = FakePipeline()

    async def main() -> None:
        async with _serving(pipeline) as stub:
            await test(stub, pipeline)

    asyncio.run(main())
    return pipeline


def _trailers(err: grpc.aio.AioRpcError) -> dict[str, str]:
    return {k: v for k, v in err.trailing_metadata() or ()}


def test_unary_returns_the_pipeline_result() -> None:
    async def test(stub: Stub, _: FakePipeline) -> None:
        reply = await stub.GroundWindow(grounding_pb2.GroundWindowRequest(window=_window("w0")))
        result = grpc_convert.result_from_proto(reply)
        assert (result.window_id, result.description, result.counts) == (
            "w0", "1 frames", {"frames": 1})

    assert _run(test).seen == ["w0"]


def test_gzip_compressed_calls_and_streams() -> None:
    """A robot on a thin link compresses its messages (grpc's per-call gzip); the server
    reads them as the plain ones."""
    async def test(stub: Stub, _: FakePipeline) -> None:
        gz = grpc.Compression.Gzip
        reply = await stub.GroundWindow(
            grounding_pb2.GroundWindowRequest(window=_window("z0")), compression=gz)
        assert grpc_convert.result_from_proto(reply).description == "1 frames"

        async def requests() -> AsyncIterator[grounding_pb2.GroundWindowRequest]:
            for seq in (1, 2):
                yield grounding_pb2.GroundWindowRequest(window=_window(f"z{seq}", seq))

        replies = [r async for r in stub.StreamWindows(requests(), compression=gz)]
        assert [(r.window_id, r.WhichOneof("payload")) for r in replies] == [
            ("z1", "result"), ("z2", "result")]

    assert _run(test).seen == ["z0", "z1", "z2"]


def test_a_repeated_window_says_it_is_the_stored_result() -> None:
    """REST's X-PGG-Duplicate: initial metadata pgg-duplicate (unary), a field (stream)."""
    async def test(stub: Stub, _: FakePipeline) -> None:
        for expected in ("false", "true"):
            call = stub.GroundWindow(grounding_pb2.GroundWindowRequest(window=_window("d0")))
            await call
            assert dict(await call.initial_metadata())["pgg-duplicate"] == expected

        async def requests() -> AsyncIterator[grounding_pb2.GroundWindowRequest]:
            for window_id in ("d1", "d1", "d0"):
                yield grounding_pb2.GroundWindowRequest(window=_window(window_id))

        replies = [r async for r in stub.StreamWindows(requests())]
        assert [(r.window_id, r.duplicate) for r in replies] == [
            ("d1", False), ("d1", True), ("d0", True)]

    _run(test)


UNARY_ERRORS = [
    ("late", grpc.StatusCode.ABORTED, "conflict", None, "late windows are rejected"),
    ("down", grpc.StatusCode.UNAVAILABLE, "upstream unavailable", None, "state store"),
    ("bad-geometry", grpc.StatusCode.INVALID_ARGUMENT, "invalid input",
     "frames[0].detections[0].bbox_xyxy_px", "frames[0].detections[0].bbox_xyxy_px: outside"),
    ("crash", grpc.StatusCode.INTERNAL, "pgg error", None, "gateway log"),
]


@pytest.mark.parametrize(("window_id", "code", "title", "field", "details"), UNARY_ERRORS,
                         ids=[row[0] for row in UNARY_ERRORS])
def test_unary_errors_follow_the_table(window_id: str, code: grpc.StatusCode, title: str,
                                       field: str | None, details: str,
                                       caplog: pytest.LogCaptureFixture) -> None:
    async def test(stub: Stub, _: FakePipeline) -> None:
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await stub.GroundWindow(grounding_pb2.GroundWindowRequest(window=_window(window_id)))
        assert err.value.code() == code
        assert details in err.value.details()
        assert "secret" not in err.value.details()
        trailers = _trailers(err.value)
        assert trailers["pgg-error-title"] == title
        assert trailers.get("pgg-error-field") == field
        assert "pgg-error-limit" not in trailers  # none of these exceeds a setting

    with caplog.at_level(logging.ERROR, logger="services.gateway.grpc_server"):
        _run(test)
    assert ("secret internals" in caplog.text) == (window_id == "crash")


@pytest.mark.parametrize(("request_", "field"), [
    (grounding_pb2.GroundWindowRequest(), "window"),
    (grounding_pb2.GroundWindowRequest(window=_window("w", lat_deg=91.0)),
     "frames[0].pose.lat_deg"),
    (grounding_pb2.GroundWindowRequest(window=_window("w", seq=-3)), "seq"),
], ids=["no-window", "lat-out-of-range", "negative-seq"])
def test_invalid_window_is_invalid_argument_naming_the_field(
        request_: grounding_pb2.GroundWindowRequest, field: str) -> None:
    async def test(stub: Stub, _: FakePipeline) -> None:
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await stub.GroundWindow(request_)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert err.value.details().startswith(f"{field}: ")
        assert _trailers(err.value)["pgg-error-field"] == field

    assert _run(test).seen == []  # rejected before the pipeline


def test_stream_answers_every_window_in_order_and_survives_errors() -> None:
    ids = ["w0", "late", "w1", "bad-pose", "crash", "down", "w2"]

    async def test(stub: Stub, _: FakePipeline) -> None:
        async def requests() -> AsyncIterator[grounding_pb2.GroundWindowRequest]:
            for seq, window_id in enumerate(ids):
                lat = 123.0 if window_id == "bad-pose" else 47.14
                yield grounding_pb2.GroundWindowRequest(window=_window(window_id, seq, lat))

        replies = [r async for r in stub.StreamWindows(requests())]
        assert [r.window_id for r in replies] == ids
        kinds = {r.window_id: r.WhichOneof("payload") for r in replies}
        assert kinds == {"w0": "result", "late": "error", "w1": "result", "bad-pose": "error",
                         "crash": "error", "down": "error", "w2": "result"}
        errors = {r.window_id: r.error for r in replies if r.HasField("error")}
        assert errors["late"].code == "ABORTED" and errors["down"].code == "UNAVAILABLE"
        assert errors["crash"].code == "INTERNAL" and "secret" not in errors["crash"].message
        assert (errors["bad-pose"].code, errors["bad-pose"].field) == (
            "INVALID_ARGUMENT", "frames[0].pose.lat_deg")
        assert replies[-1].result.description == "1 frames"

    assert _run(test).seen == ["w0", "late", "w1", "crash", "down", "w2"]


def test_stream_results_arrive_before_the_client_half_closes() -> None:
    async def test(stub: Stub, _: FakePipeline) -> None:
        call = stub.StreamWindows()
        for seq in range(3):
            await call.write(grounding_pb2.GroundWindowRequest(window=_window(f"w{seq}", seq)))
            reply = await asyncio.wait_for(call.read(), timeout=10)
            assert reply.window_id == f"w{seq}" and reply.HasField("result")
        await call.done_writing()
        assert await call.read() == grpc.aio.EOF
        assert await call.code() == grpc.StatusCode.OK

    _run(test)


def test_finalize() -> None:
    async def test(stub: Stub, _: FakePipeline) -> None:
        reply = await stub.Finalize(grounding_pb2.FinalizeRequest(robot_id="r1",
                                                                  recording_id="rec"))
        assert grpc_convert.finalize_from_proto(reply) == FinalizeResult(
            robot_id="r1", recording_id="rec", windows_applied=3, speeds=[], matches=[])

    _run(test)


@pytest.mark.parametrize(("robot_id", "recording_id", "code", "field"), [
    ("r1", "unknown", grpc.StatusCode.NOT_FOUND, None),
    ("", "rec", grpc.StatusCode.INVALID_ARGUMENT, "robot_id"),
    ("r1", "a{b}", grpc.StatusCode.INVALID_ARGUMENT, "recording_id"),
    ("r1", "crash", grpc.StatusCode.INTERNAL, None),
    ("..", "rec", grpc.StatusCode.INVALID_ARGUMENT, "robot_id"),
    ("r1", "a\x85b", grpc.StatusCode.INVALID_ARGUMENT, "recording_id"),
], ids=["unknown", "empty-robot", "hash-tag-braces", "crash", "dot-segment", "c1-control"])
def test_finalize_errors(robot_id: str, recording_id: str, code: grpc.StatusCode,
                         field: str | None) -> None:
    async def test(stub: Stub, _: FakePipeline) -> None:
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await stub.Finalize(grounding_pb2.FinalizeRequest(robot_id=robot_id,
                                                              recording_id=recording_id))
        assert err.value.code() == code
        assert _trailers(err.value).get("pgg-error-field") == field

    _run(test)


def test_taken_port_fails_to_start() -> None:
    async def main() -> None:
        port = _free_port()
        first = await start_grpc_server(FakePipeline(), port)
        try:
            with pytest.raises(OSError, match=f"127.0.0.1:{port}"):
                await start_grpc_server(FakePipeline(), port)
        finally:
            await first.stop(None)

    asyncio.run(main())


@pytest.mark.parametrize(("host", "address"), [
    ("127.0.0.1", "127.0.0.1:50051"), ("0.0.0.0", "0.0.0.0:50051"), ("::1", "[::1]:50051"),
    ("localhost", "localhost:50051")])
def test_address(host: str, address: str) -> None:
    assert _address(host, 50051) == address


def test_past_the_inflight_limit_unary_calls_are_unavailable_and_streams_wait() -> None:
    """A stream's window waits for a slot: refusing it while the stream's next window is
    applied would make its retry late (409), the window lost."""
    from services.gateway.inflight import InflightLimit

    async def main() -> None:
        pipeline = HeldPipeline()
        port = _free_port()
        limit = InflightLimit(1)
        server = await start_grpc_server(pipeline, port, inflight=limit)
        try:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
                stub = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
                first = await pipeline.hold(stub)
                with pytest.raises(grpc.aio.AioRpcError) as err:
                    await stub.GroundWindow(grounding_pb2.GroundWindowRequest(
                        window=_window("w1", 1)))
                assert err.value.code() == grpc.StatusCode.UNAVAILABLE
                assert "PGG_MAX_INFLIGHT=1" in (err.value.details() or "")
                trailers = dict(err.value.trailing_metadata() or ())
                assert trailers["grpc-retry-pushback-ms"] == "1000"  # REST's Retry-After: 1
                assert trailers["pgg-error-title"] == "overloaded"

                async def requests() -> AsyncIterator[grounding_pb2.GroundWindowRequest]:
                    for seq, window_id in ((2, "w2"), (3, "w3")):
                        yield grounding_pb2.GroundWindowRequest(window=_window(window_id, seq))

                replies: list[Any] = []

                async def read() -> None:
                    replies.extend([r async for r in stub.StreamWindows(requests())])

                reader = asyncio.ensure_future(read())
                await asyncio.sleep(0.3)
                assert replies == [] and not reader.done()  # w2 waits for the slot
                pipeline.gate.set()
                await first
                await asyncio.wait_for(reader, 10)
                assert [r.window_id for r in replies] == ["w2", "w3"]
                assert all(r.HasField("result") for r in replies)
        finally:
            await server.stop(None)
        assert pipeline.seen == ["held", "w2", "w3"]  # the refused unary never reached it
        assert limit.current == 0

    asyncio.run(main())


def test_a_refused_unary_call_is_retried_by_a_retry_policy_after_the_pushback() -> None:
    """A client whose channel retries UNAVAILABLE (gRPC's retry policy, backoff 50 ms)
    waits the refusal's pushback (1 s) instead: the slot, freed 0.3 s after the
    refusal, is free for the second attempt. Without the pushback the second attempt
    would come after 50 ms, be refused again and end the call."""
    import json as _json

    from services.gateway.inflight import InflightLimit

    async def main() -> None:
        pipeline = HeldPipeline()
        refusals: list[float] = []
        loop = asyncio.get_running_loop()

        def refused(_: Exception) -> None:
            refusals.append(loop.time())
            if len(refusals) == 1:
                loop.call_later(0.3, pipeline.gate.set)

        limit = InflightLimit(1, on_refused=refused)
        port = _free_port()
        server = await start_grpc_server(pipeline, port, inflight=limit)
        retry = {"methodConfig": [{
            "name": [{"service": "pgg.v1.Grounding"}],
            "retryPolicy": {"maxAttempts": 2, "initialBackoff": "0.05s",
                            "maxBackoff": "0.05s", "backoffMultiplier": 1,
                            "retryableStatusCodes": ["UNAVAILABLE"]}}]}
        options = [("grpc.enable_retries", 1), ("grpc.service_config", _json.dumps(retry))]
        try:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{port}",
                                                 options=options) as channel:
                stub = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
                first = await pipeline.hold(stub)
                reply = await stub.GroundWindow(grounding_pb2.GroundWindowRequest(
                    window=_window("w1", 1)))
                await first
        finally:
            await server.stop(None)
        assert reply.window_id == "w1"
        assert len(refusals) == 1  # refused once, then served on the retry
        assert pipeline.seen == ["held", "w1"]

    asyncio.run(main())


def test_a_window_over_a_limit_names_the_setting_unary_and_streamed() -> None:
    """problem+json's ``limit``: the trailer ``pgg-error-limit``, a stream's ``Error.limit``."""
    async def test(stub: Stub, _: FakePipeline) -> None:
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await stub.GroundWindow(grounding_pb2.GroundWindowRequest(window=_window("too-long")))
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert err.value.details() == "frames: 3 frames exceed the limit PGG_MAX_FRAMES=2"
        trailers = _trailers(err.value)
        assert (trailers["pgg-error-field"], trailers["pgg-error-limit"]) == (
            "frames", "PGG_MAX_FRAMES")

        async def requests() -> AsyncIterator[grounding_pb2.GroundWindowRequest]:
            yield grounding_pb2.GroundWindowRequest(window=_window("too-long"))
            yield grounding_pb2.GroundWindowRequest(window=_window("late"))

        replies = [r async for r in stub.StreamWindows(requests())]
        assert (replies[0].error.field, replies[0].error.limit) == ("frames", "PGG_MAX_FRAMES")
        assert not replies[1].error.HasField("limit")  # only where a limit was passed

    _run(test)


# ------------------------------------------------ messages gRPC does not decode for us

GARBAGE = b"\x0a\x05\xff\xfe\xfd"  # field 1 (window), 5 bytes that are no Window


def _raw(channel: grpc.aio.Channel, method: str) -> Any:
    return channel.unary_unary(f"/pgg.v1.Grounding/{method}")  # bytes in, bytes out


def test_a_message_that_does_not_decode_is_invalid_argument_not_unknown() -> None:
    async def main() -> None:
        port = _free_port()
        server = await start_grpc_server(FakePipeline(), port)
        try:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
                for method in ("GroundWindow", "Finalize"):
                    with pytest.raises(grpc.aio.AioRpcError) as info:
                        await _raw(channel, method)(GARBAGE)
                    assert info.value.code() is grpc.StatusCode.INVALID_ARGUMENT, method
                    assert "does not decode" in (info.value.details() or "")
                    assert _trailers(info.value)["pgg-error-field"] == "request"
        finally:
            await server.stop(None)

    asyncio.run(main())


def test_a_stream_answers_an_undecodable_or_oversize_message_and_goes_on() -> None:
    big = grounding_pb2.GroundWindowRequest(window=_window("big"))
    big.window.description = "x" * 3000
    limit = len(big.SerializeToString()) - 1
    ok = [grounding_pb2.GroundWindowRequest(window=_window(f"w{i}", seq=i)).SerializeToString()
          for i in range(2)]

    async def main() -> list[Any]:
        port = _free_port()
        server = await start_grpc_server(FakePipeline(), port, max_message_bytes=limit)
        try:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
                stream = channel.stream_stream("/pgg.v1.Grounding/StreamWindows",
                                               response_deserializer=grounding_pb2.
                                               StreamResponse.FromString)
                call = stream(iter([ok[0], GARBAGE, big.SerializeToString(), ok[1]]))
                return [r async for r in call]
        finally:
            await server.stop(None)

    replies = asyncio.run(main())
    assert [r.WhichOneof("payload") for r in replies] == ["result", "error", "error", "result"]
    assert [r.window_id for r in replies] == ["w0", "", "", "w1"]
    bad, large = replies[1].error, replies[2].error
    assert (bad.code, bad.field) == ("INVALID_ARGUMENT", "request")
    assert (large.code, large.field, large.limit) == ("RESOURCE_EXHAUSTED", "window",
                                                      "PGG_MAX_BODY_BYTES")
    assert large.title == "payload too large"  # REST's 413 title
    assert f"exceeds PGG_MAX_BODY_BYTES ({limit} bytes)" in large.message


def test_a_unary_window_over_the_limit_is_resource_exhausted_naming_the_setting() -> None:
    request = grounding_pb2.GroundWindowRequest(window=_window("big"))
    request.window.description = "x" * 3000

    async def main() -> grpc.aio.AioRpcError:
        port = _free_port()
        server = await start_grpc_server(FakePipeline(), port, max_message_bytes=2000)
        try:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
                stub = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
                with pytest.raises(grpc.aio.AioRpcError) as info:
                    await stub.GroundWindow(request)
                return info.value
        finally:
            await server.stop(None)

    err = asyncio.run(main())
    assert err.code() is grpc.StatusCode.RESOURCE_EXHAUSTED
    assert _trailers(err)["pgg-error-limit"] == "PGG_MAX_BODY_BYTES"


# ------------------------------------------------------------------------- health

def test_health_follows_readiness_and_says_not_serving_on_stop() -> None:
    ready = {"now": True}

    async def is_ready() -> bool:
        return ready["now"]

    async def status(stub: Any) -> int:
        reply = await stub.Check(health_pb2.HealthCheckRequest(service="pgg.v1.Grounding"))
        return int(reply.status)

    async def until(stub: Any, want: int) -> None:
        for _ in range(500):
            if await status(stub) == want:
                return
            await asyncio.sleep(0.01)
        raise AssertionError(f"health never became {want}")

    async def main() -> list[int]:
        port = _free_port()
        server = await start_grpc_server(FakePipeline(), port, ready=is_ready,
                                         health_check_s=0.02)
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
            stub: Any = health_pb2_grpc.HealthStub(channel)
            serving, not_serving = (health_pb2.HealthCheckResponse.SERVING,
                                    health_pb2.HealthCheckResponse.NOT_SERVING)
            assert await status(stub) == serving
            ready["now"] = False  # e.g. Redis down: /readyz is 503
            await until(stub, not_serving)
            ready["now"] = True
            await until(stub, serving)
            watch = stub.Watch(health_pb2.HealthCheckRequest(service=""))
            seen = [int((await watch.read()).status)]
            stopping = asyncio.ensure_future(server.stop(1.0))
            seen.append(int((await watch.read()).status))
            watch.cancel()
            await stopping
            return seen

    assert asyncio.run(main()) == [1, 2]  # SERVING, then NOT_SERVING as the server stops


def test_health_is_not_serving_from_the_start_when_not_ready() -> None:
    async def never_ready() -> bool:
        return False

    async def main() -> int:
        port = _free_port()
        server = await start_grpc_server(FakePipeline(), port, ready=never_ready,
                                         health_check_s=3600.0)
        try:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
                stub: Any = health_pb2_grpc.HealthStub(channel)
                reply = await stub.Check(health_pb2.HealthCheckRequest(service=""))
                return int(reply.status)
        finally:
            await server.stop(None)

    assert asyncio.run(main()) == health_pb2.HealthCheckResponse.NOT_SERVING


def test_health_is_not_serving_while_readiness_is_first_checked() -> None:
    """The port opens before the first readiness check ends (a stage that accepts and
    never answers holds it for PGG_STAGE_TIMEOUT_S): until then, NOT_SERVING."""
    release = asyncio.Event()

    async def slow_ready() -> bool:
        await release.wait()
        return True

    async def main() -> tuple[int, int]:
        port = _free_port()
        starting = asyncio.ensure_future(start_grpc_server(
            FakePipeline(), port, ready=slow_ready, health_check_s=3600.0))
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
            stub: Any = health_pb2_grpc.HealthStub(channel)
            request = health_pb2.HealthCheckRequest(service="pgg.v1.Grounding")
            early = await stub.Check(request, wait_for_ready=True)
            release.set()
            server = await starting
            try:
                return int(early.status), int((await stub.Check(request)).status)
            finally:
                await server.stop(None)

    assert asyncio.run(main()) == (health_pb2.HealthCheckResponse.NOT_SERVING,
                                   health_pb2.HealthCheckResponse.SERVING)
