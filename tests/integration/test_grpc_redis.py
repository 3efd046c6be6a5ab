"""gRPC streaming over real Redis: Redis killed mid-stream gives UNAVAILABLE, then resumes."""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import grpc
import pytest

from pgg.grounding.window import GroundingConfig
from pgg.osm import BUNDLED_MAP, OsmMap, load_map
from pgg.pipeline import LocalGrounding, Pipeline
from pgg.schemas import GroundedResult, Window
from pgg.sim.walk import WalkConfig, walk_windows
from pgg.state import MemoryStore, RecordingKey, store_from_url
from services.gateway import grpc_convert
from services.gateway.grpc_server import start_grpc_server
from services.gateway.pb import grounding_pb2, grounding_pb2_grpc


@pytest.fixture(scope="module")
def vaduz_map() -> OsmMap:
    return load_map(BUNDLED_MAP)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _request(window: Window) -> grounding_pb2.GroundWindowRequest:
    return grounding_pb2.GroundWindowRequest(window=grpc_convert.window_to_proto(window))


def _without_timings(result: GroundedResult) -> dict[str, Any]:
    return result.model_dump(exclude={"timings_ms"})


def test_redis_down_mid_stream_is_unavailable_then_resumes(vaduz_map: OsmMap,
                                                            redis_factory: Any) -> None:
    # AOF with fsync always: a SIGKILLed Redis comes back with what it had acknowledged
    redis_server = redis_factory(persistent=True)
    windows, _ = walk_windows(vaduz_map, WalkConfig(seed=11, n_windows=3))
    config = GroundingConfig()

    async def main() -> None:
        embedded = Pipeline(MemoryStore(), LocalGrounding(vaduz_map, config), config=config)
        expected = [_without_timings(await embedded.process(w)) for w in windows]
        final = await embedded.finalize(RecordingKey(windows[0].robot_id,
                                                     windows[0].recording_id))
        pipeline = Pipeline(store_from_url(redis_server.url), LocalGrounding(vaduz_map, config),
                            config=config)
        port = _free_port()
        server = await start_grpc_server(pipeline, port)
        try:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
                stub: Any = grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]
                call = stub.StreamWindows()

                async def send(window: Window) -> grounding_pb2.StreamResponse:
                    await call.write(_request(window))
                    reply: grounding_pb2.StreamResponse = await asyncio.wait_for(call.read(), 20)
                    return reply

                first = await send(windows[0])
                assert _without_timings(grpc_convert.result_from_proto(first.result)) == (
                    expected[0])

                await asyncio.to_thread(redis_server.stop)
                t0 = time.perf_counter()
                down = await send(windows[1])
                assert time.perf_counter() - t0 < 5.0  # fails fast, no hanging retries
                assert down.WhichOneof("payload") == "error"
                assert down.error.code == "UNAVAILABLE" and "state store" in down.error.message

                await asyncio.to_thread(redis_server.start)
                for window, want in zip(windows[1:], expected[1:], strict=True):
                    reply = await send(window)  # the same stream, still open
                    assert reply.WhichOneof("payload") == "result", reply.error.message
                    assert _without_timings(grpc_convert.result_from_proto(reply.result)) == want
                await call.done_writing()
                assert await call.code() == grpc.StatusCode.OK

                done = await stub.Finalize(grounding_pb2.FinalizeRequest(
                    robot_id=windows[0].robot_id, recording_id=windows[0].recording_id))
                assert grpc_convert.finalize_from_proto(done) == final  # nothing half-applied
        finally:
            await server.stop(None)
            await pipeline.close()
            await embedded.close()

    asyncio.run(main())
