"""Local and remote stages give identical results; the multi-process REST topology
(gateway + three stage services as uvicorn processes, real Redis) equals embedded mode."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.pipeline import PipelineConfig, build_pipeline, recording_key
from pgg.schemas import Window
from pgg.sim.walk import WalkConfig, walk_windows
from services.common.procs import Child, start_service

N_WINDOWS = 5


@pytest.fixture(scope="module")
def windows() -> list[Window]:
    # Until the bundled sample recording lands: the simulated walk on the bundled map.
    return walk_windows(load_map(BUNDLED_MAP), WalkConfig(n_windows=N_WINDOWS))[0]


@pytest.fixture(scope="module")
def stages() -> Iterator[dict[str, Child]]:
    procs: dict[str, Child] = {}
    try:
        for name in ("grounding", "perception", "augmentation"):
            procs[name] = start_service(name)
        yield procs
    finally:
        for p in procs.values():
            p.stop()


def _remote_config(stages: dict[str, Child], **kw: Any) -> PipelineConfig:
    return PipelineConfig(grounding_url=stages["grounding"].url,
                          perception_url=stages["perception"].url,
                          augmentation_url=stages["augmentation"].url, **kw)


def _strip(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k != "timings_ms"}


async def _run(cfg: PipelineConfig, windows: list[Window]) -> dict[str, Any]:
    pipe = build_pipeline(cfg)
    try:
        results = [_strip(json.loads((await pipe.process(w)).model_dump_json()))
                   for w in windows]
        key = recording_key(windows[0].robot_id, windows[0].recording_id)
        tracks = (await pipe.tracks(key)).model_dump()
        final = (await pipe.finalize(key)).model_dump()
        return {"results": results, "tracks": tracks, "final": final}
    finally:
        await pipe.close()


@pytest.mark.parametrize("model", ["default", "paper"])
def test_local_and_remote_stages_are_identical(stages: dict[str, Child],
                                               windows: list[Window], model: str) -> None:
    local = asyncio.run(_run(PipelineConfig(model=model), windows))
    remote = asyncio.run(_run(_remote_config(stages, model=model), windows))
    assert remote == local
    assert local["final"]["speeds"] and local["final"]["matches"]


def test_gateway_process_with_redis_equals_embedded(stages: dict[str, Child],
                                                    windows: list[Window],
                                                    redis_server: Any) -> None:
    embedded = asyncio.run(_run(PipelineConfig(), windows))
    env = {"PGG_REDIS_URL": redis_server.url, "PGG_GROUNDING_URL": stages["grounding"].url,
           "PGG_PERCEPTION_URL": stages["perception"].url,
           "PGG_AUGMENTATION_URL": stages["augmentation"].url}
    gateway = start_service("gateway", env)
    try:
        with httpx.Client(base_url=gateway.url, timeout=30.0) as client:
            ready = client.get("/readyz")
            assert ready.status_code == 200, ready.text
            results = []
            for w in windows:
                resp = client.post("/v1/windows", content=w.model_dump_json(),
                                   headers={"content-type": "application/json"})
                assert resp.status_code == 200, resp.text
                results.append(_strip(resp.json()))
            again = client.post("/v1/windows", content=windows[-1].model_dump_json(),
                                headers={"content-type": "application/json"})
            assert _strip(again.json()) == results[-1]
            stale = windows[0].model_copy(update={"window_id": "resent-under-a-new-id"})
            late = client.post("/v1/windows", content=stale.model_dump_json(),
                               headers={"content-type": "application/json"})
            assert late.status_code == 409 and late.json()["title"] == "conflict"
            base = f"/v1/recordings/{windows[0].robot_id}/{windows[0].recording_id}"
            tracks = client.get(f"{base}/tracks").json()
            final = client.post(f"{base}/finalize").json()
            metrics = client.get("/metrics").text
            assert client.delete(base).json()["deleted_keys"] > 0
            assert client.get(f"{base}/tracks").status_code == 404
    finally:
        gateway.stop()
    assert results == embedded["results"]
    assert tracks == embedded["tracks"] and final == embedded["final"]
    assert 'pgg_state_store_seconds_count{op="commit"}' in metrics
