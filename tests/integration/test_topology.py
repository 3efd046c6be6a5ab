"""The issue's "Must show", on the real multi-process topology.

A real ``redis-server`` and the four services as separate uvicorn processes on
loopback (gateway -> grounding / perception / augmentation over HTTP, state in
Redis, gRPC served by the same ``uvicorn services.gateway.app:create_app
--factory`` process that Docker, compose and Kubernetes run). A simulated
recording (:func:`pgg.sim.simulate`, 30 s = 10 windows) goes through it and is
compared with embedded mode: a :class:`Pipeline` with local stages on the
in-memory store, in this process.

- REST and gRPC ``StreamWindows`` give the embedded facts, field by field;
  ``Finalize`` and the stored tracks equal too.
- Exactly once: every window twice, and two gateway processes racing on each
  window, leave the Redis hashes (records, versions, high-water mark, applied
  windows) byte for byte as one clean pass.
- Redis killed mid-run: 503 problem+json fast (gRPC UNAVAILABLE), ``/readyz``
  503, and after the restart the rest of the recording ends exactly as a clean
  pass (nothing half-applied).

The stage services, the Redis of the first tests and the two gateways start once
per module; recordings are kept apart by their ``recording_id``.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import grpc
import httpx
import psutil
import pytest
import redis
from grpc_health.v1 import health_pb2, health_pb2_grpc

from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.pipeline import PipelineConfig, build_pipeline, recording_key
from pgg.schemas import Window
from pgg.sim import simulate
from pgg.state import RecordingKey
from services.common.procs import Child, free_port, start_service, start_services
from services.gateway import grpc_convert
from services.gateway.grpc_server import SERVICE_NAME
from services.gateway.pb import grounding_pb2, grounding_pb2_grpc

SEED = 3
FAIL_FAST_S = 3.0
JSON = {"content-type": "application/json"}
RESULT_FIELDS = ("window_id", "description", "facts", "counts", "skipped", "augmentation")

Doc = dict[str, Any]


# --------------------------------------------------------------------------- helpers


@dataclass(frozen=True)
class Gateway:
    proc: Child
    grpc_target: str

    @property
    def url(self) -> str:
        return self.proc.url


@dataclass(frozen=True)
class Embedded:
    """One clean pass in embedded mode (timings dropped; ids of the original recording)."""

    results: list[Doc]
    tracks: Doc
    final: Doc
    records: dict[str, bytes]


def _as_recording(windows: Sequence[Window], recording_id: str) -> list[Window]:
    """The same windows (same window ids and seqs) under another recording id."""
    return [w.model_copy(update={"recording_id": recording_id}) for w in windows]


def _key(windows: Sequence[Window]) -> RecordingKey:
    return recording_key(windows[0].robot_id, windows[0].recording_id)


def _base(windows: Sequence[Window]) -> str:
    return f"/v1/recordings/{windows[0].robot_id}/{windows[0].recording_id}"


def _strip(result: Doc) -> Doc:
    return {k: v for k, v in result.items() if k != "timings_ms"}


def _relabel(doc: Doc, recording_id: str) -> Doc:
    """An embedded tracks/finalize document as it reads for ``recording_id``."""
    return {**doc, "recording_id": recording_id}


def _assert_same_results(got: Sequence[Doc], want: Sequence[Doc], how: str) -> None:
    assert len(got) == len(want), how
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        for field in RESULT_FIELDS:
            assert g[field] == w[field], f"{how}: window {i} differs in {field!r}"
        assert set(g) - {"timings_ms"} == set(w) - {"timings_ms"} == set(RESULT_FIELDS), how


def _post(client: httpx.Client, window: Window) -> httpx.Response:
    return client.post("/v1/windows", content=window.model_dump_json(), headers=JSON)


def _post_all(client: httpx.Client, windows: Sequence[Window]) -> list[Doc]:
    out = []
    for w in windows:
        resp = _post(client, w)
        assert resp.status_code == 200, resp.text
        assert resp.headers["x-pgg-duplicate"] == "false"
        out.append(resp.json())
    return out


def _stored(redis_url: str, key: RecordingKey) -> Doc:
    """What Redis holds for a recording: record bytes, versions, hwm, applied window ids."""
    prefix = key.prefix()
    with redis.Redis.from_url(redis_url) as r:
        windows = sorted(k.decode()[len(prefix) + 2:]
                         for k in r.scan_iter(match=_glob(prefix) + "w:*"))
        return {"records": r.hgetall(prefix + "rec"), "versions": r.hgetall(prefix + "ver"),
                "meta": r.hgetall(prefix + "meta"), "windows": windows}


def _glob(prefix: str) -> str:
    return "".join("\\" + c if c in "*?[]\\" else c for c in prefix)


def _check_against_embedded(client: httpx.Client, windows: Sequence[Window],
                            embedded: Embedded, redis_url: str) -> Doc:
    """Tracks, finalize and the stored records equal embedded mode; returns the stored state."""
    rec_id = windows[0].recording_id
    stored = _stored(redis_url, _key(windows))
    assert {k.decode(): v for k, v in stored["records"].items()} == embedded.records
    assert stored["meta"] == {b"hwm": str(windows[-1].seq).encode()}
    tracks = client.get(f"{_base(windows)}/tracks")
    assert tracks.status_code == 200, tracks.text
    assert tracks.json() == _relabel(embedded.tracks, rec_id)
    final = client.post(f"{_base(windows)}/finalize")
    assert final.status_code == 200, final.text
    assert final.json() == _relabel(embedded.final, rec_id)
    return stored


def _stub(channel: grpc.Channel) -> Any:
    return grounding_pb2_grpc.GroundingStub(channel)  # type: ignore[no-untyped-call]


def _request(window: Window) -> grounding_pb2.GroundWindowRequest:
    return grounding_pb2.GroundWindowRequest(window=grpc_convert.window_to_proto(window))


def _result_doc(message: Any) -> Doc:
    return json.loads(grpc_convert.result_from_proto(message).model_dump_json())


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def recording() -> list[Window]:
    windows = simulate(load_map(BUNDLED_MAP), seed=SEED, minutes=0.5).windows
    assert len(windows) == 10
    return windows


@pytest.fixture(scope="module")
def embedded(recording: list[Window]) -> Embedded:
    async def run() -> Embedded:
        pipe = build_pipeline(PipelineConfig())  # local stages, in-memory store
        try:
            results = [_strip(json.loads((await pipe.process(w)).model_dump_json()))
                       for w in recording]
            key = _key(recording)
            tracks = json.loads((await pipe.tracks(key)).model_dump_json())
            records = await pipe.store.tracks(key)
            final = json.loads((await pipe.finalize(key)).model_dump_json())
            return Embedded(results, tracks, final, records)
        finally:
            await pipe.close()

    done = asyncio.run(run())
    assert done.final["speeds"] and done.final["matches"] and done.tracks["n_persons"] > 0
    return done


@pytest.fixture(scope="module")
def stages() -> Iterator[dict[str, Child]]:
    procs = start_services({name: (name, None)
                            for name in ("grounding", "perception", "augmentation")})
    yield procs
    for p in procs.values():
        p.stop()


def _gateway_env(stages: dict[str, Child], redis_url: str, grpc_port: int) -> dict[str, str]:
    return {"PGG_REDIS_URL": redis_url, "PGG_GRPC_PORT": str(grpc_port),
            "PGG_HOST": "127.0.0.1", "PGG_GROUNDING_URL": stages["grounding"].url,
            "PGG_PERCEPTION_URL": stages["perception"].url,
            "PGG_AUGMENTATION_URL": stages["augmentation"].url}


def _start_gateways(stages: dict[str, Child], redis_url: str, n: int) -> list[Gateway]:
    ports = [free_port() for _ in range(n)]
    procs = start_services({f"gateway{i}": ("gateway", _gateway_env(stages, redis_url, port))
                            for i, port in enumerate(ports)})
    return [Gateway(p, f"127.0.0.1:{port}") for p, port in zip(procs.values(), ports,
                                                               strict=True)]


@pytest.fixture(scope="module")
def gateways(stages: dict[str, Child], redis_session: Any) -> Iterator[list[Gateway]]:
    """Two gateway processes on the same Redis, each serving REST and gRPC."""
    gws = _start_gateways(stages, redis_session.url, 2)
    yield gws
    for g in gws:
        g.proc.stop()


@pytest.fixture(scope="module")
def clean_pass(gateways: list[Gateway], recording: list[Window], embedded: Embedded,
               redis_session: Any) -> Doc:
    """One clean REST pass of the recording through the first gateway; its stored state."""
    windows = _as_recording(recording, "clean-rest")
    with httpx.Client(base_url=gateways[0].url, timeout=30.0) as client:
        ready = client.get("/readyz")
        assert ready.status_code == 200, ready.text
        results = _post_all(client, windows)
        _assert_same_results([_strip(r) for r in results], embedded.results, "REST")
        stored = _check_against_embedded(client, windows, embedded, redis_session.url)
    assert stored["windows"] == sorted(w.window_id for w in windows)
    return stored


# --------------------------------------------------------------------------- tests


def test_rest_and_grpc_streaming_on_the_topology_equal_embedded(
        gateways: list[Gateway], recording: list[Window], embedded: Embedded,
        clean_pass: Doc, redis_session: Any) -> None:
    # REST: the clean pass (clean_pass asserts results, tracks, finalize, records).
    assert clean_pass["records"]
    # gRPC, served by the uvicorn factory process itself (PGG_GRPC_PORT): one
    # StreamWindows stream carries the whole recording, in order.
    windows = _as_recording(recording, "clean-grpc")
    with grpc.insecure_channel(gateways[0].grpc_target) as channel:
        health = health_pb2_grpc.HealthStub(channel).Check(
            health_pb2.HealthCheckRequest(service=SERVICE_NAME), timeout=10)
        assert health.status == health_pb2.HealthCheckResponse.SERVING
        stub = _stub(channel)
        replies = list(stub.StreamWindows(iter([_request(w) for w in windows]), timeout=60))
        assert [r.window_id for r in replies] == [w.window_id for w in windows]
        assert [r.WhichOneof("payload") for r in replies] == ["result"] * len(windows), [
            r.error.message for r in replies if r.WhichOneof("payload") == "error"]
        _assert_same_results([_result_doc(r.result) for r in replies], embedded.results,
                             "gRPC StreamWindows")
        with httpx.Client(base_url=gateways[1].url, timeout=30.0) as client:
            tracks = client.get(f"{_base(windows)}/tracks").json()
        assert tracks == _relabel(embedded.tracks, "clean-grpc")
        done = stub.Finalize(grounding_pb2.FinalizeRequest(
            robot_id=windows[0].robot_id, recording_id="clean-grpc"), timeout=30)
        final = json.loads(grpc_convert.finalize_from_proto(done).model_dump_json())
        assert final == _relabel(embedded.final, "clean-grpc")
    stored = _stored(redis_session.url, _key(windows))
    assert stored == clean_pass  # the same bytes in Redis whichever API carried it


def test_every_window_twice_leaves_the_state_of_one_clean_pass(
        gateways: list[Gateway], recording: list[Window], embedded: Embedded,
        clean_pass: Doc, redis_session: Any) -> None:
    windows = _as_recording(recording, "twice")
    with httpx.Client(base_url=gateways[0].url, timeout=30.0) as client:
        for w in windows:  # a client that retries every window at once
            first, again = _post(client, w), _post(client, w)
            assert first.status_code == again.status_code == 200, first.text
            assert (first.headers["x-pgg-duplicate"], again.headers["x-pgg-duplicate"]) == (
                "false", "true")
            assert again.content == first.content  # the stored result, timings included
        for w in windows:  # and then the whole recording once more (a replayed upload)
            resp = _post(client, w)
            assert resp.status_code == 200 and resp.headers["x-pgg-duplicate"] == "true"
        stored = _check_against_embedded(client, windows, embedded, redis_session.url)
    assert stored == clean_pass


def test_two_gateways_racing_leave_the_state_of_one_clean_pass(
        gateways: list[Gateway], recording: list[Window], embedded: Embedded,
        clean_pass: Doc, redis_session: Any) -> None:
    windows = _as_recording(recording, "raced")
    clients = [httpx.Client(base_url=g.url, timeout=30.0) for g in gateways]
    barrier = threading.Barrier(len(clients))

    def send(client: httpx.Client, window: Window) -> httpx.Response:
        barrier.wait(timeout=30)  # both requests leave together
        return _post(client, window)

    try:
        with ThreadPoolExecutor(len(clients)) as pool:
            for w in windows:
                replies = list(pool.map(send, clients, [w] * len(clients)))
                assert [r.status_code for r in replies] == [200, 200], [r.text for r in replies]
                assert replies[0].content == replies[1].content  # one result for both
                assert sorted(r.headers["x-pgg-duplicate"] for r in replies) == [
                    "false", "true"]  # applied by exactly one gateway
        stored = _check_against_embedded(clients[1], windows, embedded, redis_session.url)
    finally:
        for c in clients:
            c.close()
    assert stored == clean_pass


def test_worker_processes_share_the_state_of_one_clean_pass(
        stages: dict[str, Child], recording: list[Window], embedded: Embedded,
        clean_pass: Doc, redis_session: Any) -> None:
    """A grounding service and a REST gateway with two uvicorn workers each
    (``uvicorn --workers 2``): windows of one recording land on either worker, in
    turn and racing, and the state equals one clean pass."""
    grounding = start_service("grounding", name="grounding-w2", workers=2)
    env = {**_gateway_env(stages, redis_session.url, 0), "PGG_GROUNDING_URL": grounding.url}
    del env["PGG_GRPC_PORT"]  # gRPC is one listener per port: not with several workers
    gateway = start_service("gateway", env, name="gateway-w2", workers=2)
    try:
        for proc in (gateway, grounding):
            workers = [c for c in psutil.Process(proc.pid).children()
                       if "resource_tracker" not in " ".join(c.cmdline())]
            assert len(workers) == 2, [c.cmdline() for c in workers]
        windows = _as_recording(recording, "workers")
        clients = [httpx.Client(base_url=gateway.url, timeout=30.0) for _ in range(2)]
        results: list[Doc] = []
        try:
            with ThreadPoolExecutor(2) as pool:
                for w in windows:  # two connections, so the kernel spreads them
                    replies = list(pool.map(_post, clients, [w, w]))
                    assert [r.status_code for r in replies] == [200, 200], [
                        r.text for r in replies]
                    assert replies[0].content == replies[1].content
                    results.append(_strip(replies[0].json()))
            _assert_same_results(results, embedded.results, "two workers")
            stored = _check_against_embedded(clients[0], windows, embedded,
                                             redis_session.url)
        finally:
            for c in clients:
                c.close()
    finally:
        gateway.stop()
        grounding.stop()
    assert stored == clean_pass


def test_redis_killed_mid_run_fails_fast_then_resumes_without_half_applied_state(
        stages: dict[str, Child], recording: list[Window], embedded: Embedded,
        clean_pass: Doc, redis_factory: Callable[..., Any]) -> None:
    server = redis_factory(persistent=True)  # AOF, fsync always: survives the SIGKILL
    windows = _as_recording(recording, "clean-rest")  # same ids as the clean pass
    (gateway,) = _start_gateways(stages, server.url, 1)
    cut = 4
    try:
        with httpx.Client(base_url=gateway.url, timeout=30.0) as client, \
                grpc.insecure_channel(gateway.grpc_target) as channel:
            stub = _stub(channel)
            results = _post_all(client, windows[:cut])

            server.stop()
            t0 = time.monotonic()
            down = _post(client, windows[cut])
            assert time.monotonic() - t0 < FAIL_FAST_S
            assert down.status_code == 503, down.text
            assert down.headers["content-type"].startswith("application/problem+json")
            problem = down.json()
            assert problem["status"] == 503 and "state store" in problem["detail"]
            assert {"type", "title", "status", "detail", "instance"} <= set(problem)

            t0 = time.monotonic()
            with pytest.raises(grpc.RpcError) as unary:
                stub.GroundWindow(_request(windows[cut]), timeout=30)
            assert time.monotonic() - t0 < FAIL_FAST_S
            assert unary.value.code() == grpc.StatusCode.UNAVAILABLE
            assert "state store" in (unary.value.details() or "")
            (streamed,) = stub.StreamWindows(iter([_request(windows[cut])]), timeout=30)
            assert streamed.WhichOneof("payload") == "error"
            assert streamed.error.code == "UNAVAILABLE"

            ready = client.get("/readyz")
            assert ready.status_code == 503
            assert ready.headers["content-type"].startswith("application/problem+json")
            assert "state_store" in ready.json()["detail"]

            server.start()  # same port, same AOF
            assert client.get("/readyz").status_code == 200
            results += _post_all(client, windows[cut:])  # the failed window too
            _assert_same_results([_strip(r) for r in results], embedded.results,
                                 "REST across a Redis restart")
            stored = _check_against_embedded(client, windows, embedded, server.url)
    finally:
        gateway.proc.stop()
    assert stored == clean_pass  # nothing half-applied, nothing lost
