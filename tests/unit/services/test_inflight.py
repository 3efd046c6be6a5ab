"""Load shedding at the gateway: past PGG_MAX_INFLIGHT windows a new REST window is
refused at once with 503 problem+json and Retry-After, before it is parsed; a gRPC
stream waits for a slot instead (tests/unit/grpc)."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from svc_helpers import AppClient

from pgg.errors import InvalidInput, Overloaded
from pgg.schemas import Window
from services.gateway.app import create_app
from services.gateway.inflight import InflightLimit
from services.gateway.settings import GatewaySettings

Make = Callable[[FastAPI], AppClient]


def _body(window: Window, **changes: Any) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(window.model_dump_json())
    data.update(changes)
    return data


def test_windows_past_the_limit_are_shed_and_the_slots_come_back(
        make_client: Make, walk: list[Window]) -> None:
    api = make_client(create_app(GatewaySettings(max_inflight=2)))
    pipe = api.app.state.pipeline
    real_submit = pipe.submit
    gate = asyncio.Event()
    entered = 0

    async def held(window: Window) -> Any:
        nonlocal entered
        entered += 1
        await gate.wait()
        return await real_submit(window)

    pipe.submit = held

    async def burst() -> list[Any]:
        held_two = [asyncio.ensure_future(api.client.post(
            "/v1/windows", json=_body(w, robot_id=f"r{i}"))) for i, w in enumerate(walk[:2])]
        for _ in range(500):  # until both hold their slots, inside the pipeline (<= 5 s)
            if entered == 2:
                break
            await asyncio.sleep(0.01)
        assert api.app.state.inflight.current == 2
        # a third is refused at once, even one whose body would not parse: it is not parsed
        shed = await api.client.post("/v1/windows", content=b"{not json",
                                     headers={"content-type": "application/json"})
        shed_valid = await api.client.post("/v1/windows", json=_body(walk[2], robot_id="r9"))
        gate.set()
        return [shed, shed_valid, *await asyncio.gather(*held_two)]

    shed, shed_valid, *done = api.run(burst())
    for resp in (shed, shed_valid):
        assert resp.status_code == 503, resp.text
        assert resp.headers["content-type"].startswith("application/problem+json")
        assert resp.headers["retry-after"] == "1"
        body = resp.json()
        assert body["type"] == "urn:pgg:problem:overloaded"
        assert "PGG_MAX_INFLIGHT=2" in body["detail"]
    assert [r.status_code for r in done] == [200, 200]
    assert api.app.state.inflight.current == 0
    # the slots came back; the refused window is applied when retried
    again = api.post("/v1/windows", json=_body(walk[2], robot_id="r9"))
    assert again.status_code == 200 and again.headers["x-pgg-duplicate"] == "false"
    metrics = api.get("/metrics").text
    assert 'pgg_windows_total{outcome="rejected_Overloaded"} 2.0' in metrics
    # other routes are not limited
    assert api.get("/healthz").status_code == 200


def test_a_failing_window_gives_its_slot_back(make_client: Make, walk: list[Window]) -> None:
    api = make_client(create_app(GatewaySettings(max_inflight=1)))
    for _ in range(3):
        bad = api.post("/v1/windows", json=_body(walk[0], seq=-1))
        assert bad.status_code == 422
    assert api.app.state.inflight.current == 0
    assert api.post("/v1/windows", json=_body(walk[0])).status_code == 200


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_the_limit_must_be_a_positive_int(bad: object) -> None:
    with pytest.raises(InvalidInput, match="max_inflight"):
        InflightLimit(bad)  # type: ignore[arg-type]


def test_slot_counts_and_refuses() -> None:
    refused: list[Overloaded] = []
    limit = InflightLimit(1, on_refused=refused.append)
    with limit.slot():
        with pytest.raises(Overloaded) as info, limit.slot():
            pass
        assert info.value.retry_after_s == 1 and limit.current == 1
    assert limit.current == 0 and len(refused) == 1
    with pytest.raises(RuntimeError), limit.slot():
        raise RuntimeError("a crash inside gives the slot back")
    assert limit.current == 0


def test_the_limit_holds_under_a_root_path(make_client: Make, walk: list[Window]) -> None:
    """Behind a proxy that mounts the API under a prefix (uvicorn --root-path), the
    path the middleware sees carries it."""
    api = make_client(create_app(GatewaySettings(max_inflight=1)))
    api.app.state.inflight.current = 1  # the only slot taken

    async def post() -> httpx.Response:
        transport = httpx.ASGITransport(app=api.app, root_path="/pgg")
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
            return await client.post("/pgg/v1/windows", json=_body(walk[0]))

    assert api.run(post()).status_code == 503
    api.app.state.inflight.current = 0
    assert api.run(post()).status_code == 200


def test_waiting_streams_are_served_first_come_and_a_cancelled_wait_leaks_nothing() -> None:
    async def main() -> None:
        limit = InflightLimit(1)
        order: list[str] = []

        async def stream(name: str) -> None:
            async with limit.waited_slot():
                order.append(name)
                await asyncio.sleep(0.01)

        limit.acquire()  # a REST window holds the only slot
        tasks = [asyncio.ensure_future(stream(n)) for n in ("a", "b", "c")]
        await asyncio.sleep(0.01)
        assert order == [] and limit.current == 1
        with pytest.raises(Overloaded):  # a new REST window does not jump the queue
            limit.acquire()
        tasks[1].cancel()  # b gives up waiting
        limit.release()
        await asyncio.gather(tasks[0], tasks[2])
        assert tasks[1].cancelled()
        assert order == ["a", "c"] and limit.current == 0
        limit.acquire()  # the slots all came back
        limit.release()

    asyncio.run(main())
