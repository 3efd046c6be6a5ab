"""A map replaced through one gateway reaches the other gateway's grounding replica
(real Redis, gateways and grounding services as uvicorn processes), and the Redis
map registry's keys behave as :mod:`pgg.state.maps` says."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fleet_map_data import building_window, write_maps

from pgg.state.maps import CURRENT_KEY, FILE_KEY, RedisMapRegistry, map_sha256
from services.common.procs import Child, start_services


@pytest.fixture
def maps(tmp_path: Path) -> dict[str, Path]:
    return write_maps(tmp_path)


@pytest.fixture
def fleet(maps: dict[str, Path], redis_server: Any, tmp_path: Path) -> Iterator[dict[str, Child]]:
    """Two gateways, each with its own grounding replica, one Redis; all start on map A."""
    common = {"PGG_REDIS_URL": redis_server.url, "PGG_MAP": str(maps["a"])}
    grounding = start_services({g: ("grounding", common) for g in ("g1", "g2")},
                               log_dir=tmp_path)
    try:
        gateways = start_services(
            {gw: ("gateway", {**common, "PGG_GRPC_PORT": "0", "PGG_MAP_CHECK_S": "0",
                              "PGG_GROUNDING_URL": grounding[g].url})
             for gw, g in (("gw1", "g1"), ("gw2", "g2"))}, log_dir=tmp_path)
        try:
            yield {**grounding, **gateways}
        finally:
            for child in gateways.values():
                child.stop()
    finally:
        for child in grounding.values():
            child.stop()


def _building(url: str, seq: int) -> str | None:
    body = building_window(seq).model_dump(mode="json")
    resp = httpx.post(f"{url}/v1/windows", json=body, timeout=30)
    assert resp.status_code == 200, resp.text
    (fact,) = [f for f in resp.json()["facts"] if f["kind"] == "building"]
    name: str | None = fact["name"]
    return name


def test_a_map_put_at_one_gateway_is_grounded_on_at_the_other(
        fleet: dict[str, Child], maps: dict[str, Path]) -> None:
    assert _building(fleet["gw2"].url, 0) == "Alpha"
    b = maps["b"].read_bytes()
    put = httpx.put(f"{fleet['gw1'].url}/v1/maps", params={"format": "osm"}, content=b,
                    timeout=30)
    assert put.status_code == 200, put.text
    assert put.json()["sha256"] == map_sha256(b)
    # gw2's replica g2 never saw the upload: it fetches the fleet's map from Redis
    assert httpx.get(f"{fleet['g2'].url}/v1/maps").json()["sha256"] == map_sha256(
        maps["a"].read_bytes())
    # the gateway's GET /v1/maps reports the fleet's map (its replica follows first)
    assert httpx.get(f"{fleet['gw2'].url}/v1/maps").json()["sha256"] == map_sha256(b)
    assert _building(fleet["gw2"].url, 1) == "Beta"
    assert httpx.get(f"{fleet['g2'].url}/v1/maps").json()["sha256"] == map_sha256(b)
    tracks = httpx.get(f"{fleet['gw2'].url}/v1/recordings/r/rec/tracks").json()["tracks"]
    assert ("b1", "Beta") in {(t["track_id"], t["name"]) for t in tracks}
    # a bad upload changes nothing anywhere
    bad = httpx.put(f"{fleet['gw2'].url}/v1/maps", params={"format": "osm"},
                    content=b"<osm><broken", timeout=30)
    assert bad.status_code == 422
    assert _building(fleet["gw1"].url, 2) == "Beta"


def test_redis_registry_publishes_fetches_and_expires_the_superseded(
        redis_server: Any, maps: dict[str, Path]) -> None:
    import redis

    a, b = maps["a"].read_bytes(), maps["b"].read_bytes()

    async def scenario() -> tuple[Any, ...]:
        reg = RedisMapRegistry(redis_server.url)
        try:
            before = await reg.current()
            sha_a = await reg.publish(a, "osm")
            sha_b = await reg.publish(b, "osm.gz")
            return before, sha_a, sha_b, await reg.current(), await reg.fetch(sha_b), \
                await reg.fetch("0" * 64)
        finally:
            await reg.close()

    before, sha_a, sha_b, current, file_b, missing = asyncio.run(scenario())
    assert before is None and missing is None
    assert (sha_a, sha_b) == (map_sha256(a), map_sha256(b)) and current == sha_b
    assert file_b is not None and (file_b.data, file_b.format) == (b, "osm.gz")
    client = redis.Redis.from_url(redis_server.url)
    assert client.get(CURRENT_KEY) == sha_b.encode()
    assert 0 < client.ttl(FILE_KEY.format(sha256=sha_a)) <= 86400  # superseded: expires
    assert client.ttl(FILE_KEY.format(sha256=sha_b)) == -1  # current: kept
    client.close()
