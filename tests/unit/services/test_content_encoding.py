"""Compressed request bodies (``Content-Encoding: gzip`` / ``deflate``), a byte order mark,
and every way a coded body can be wrong, through the gateway in-process."""

from __future__ import annotations

import gzip
import json
import zlib
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest
from fastapi import FastAPI
from svc_helpers import AppClient

from pgg.osm.load import BUNDLED_MAP
from pgg.schemas import Window
from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings

Make = Callable[[FastAPI], AppClient]
JSON = {"content-type": "application/json"}


@pytest.fixture
def api(make_client: Make) -> AppClient:
    return make_client(create_app(GatewaySettings()))


def _raw(window: Window, recording: str) -> bytes:
    data: dict[str, Any] = json.loads(window.model_dump_json())
    data.update(recording_id=recording, window_id=f"{recording}/0")
    return json.dumps(data).encode()


def _raw_deflate(data: bytes) -> bytes:
    z = zlib.compressobj(6, zlib.DEFLATED, -zlib.MAX_WBITS)
    return z.compress(data) + z.flush()


def _gzip_members(data: bytes) -> bytes:
    half = len(data) // 2
    return gzip.compress(data[:half]) + gzip.compress(data[half:])  # `cat a.gz b.gz`


def _result(resp: Any) -> dict[str, Any]:
    assert resp.status_code == 200, resp.text
    out: dict[str, Any] = resp.json()
    return {"description": out["description"], "facts": out["facts"]}


@pytest.mark.parametrize(("coding", "encode"), [
    ("gzip", gzip.compress),
    ("GZip", gzip.compress),  # codings are case-insensitive (RFC 9110 8.4.1)
    ("x-gzip", gzip.compress),
    ("gzip", _gzip_members),
    ("gzip", lambda d: gzip.compress(d) + b"\0" * 512),  # tape-style NUL padding
    ("deflate", zlib.compress),
    ("deflate", _raw_deflate),  # what some clients send as "deflate"
    ("identity", lambda d: d),
])
def test_a_coded_window_is_grounded_as_the_plain_one(
        api: AppClient, walk: list[Window], coding: str,
        encode: Callable[[bytes], bytes]) -> None:
    plain = _result(api.post("/v1/windows", content=_raw(walk[0], "plain"), headers=JSON))
    body = encode(_raw(walk[0], "coded"))
    coded = api.post("/v1/windows", content=body,
                     headers=JSON | {"content-encoding": coding})
    assert _result(coded) == plain
    tracks = api.get(f"/v1/recordings/{walk[0].robot_id}/coded/tracks")
    assert tracks.status_code == 200 and tracks.json()["windows_applied"] == 1


def test_a_coded_body_streamed_in_small_chunks(api: AppClient, walk: list[Window]) -> None:
    body = gzip.compress(_raw(walk[0], "chunks"))

    async def pieces() -> AsyncIterator[bytes]:
        for i in range(0, len(body), 777):
            yield body[i:i + 777]

    resp = api.post("/v1/windows", content=pieces(), headers=JSON | {"content-encoding": "gzip"})
    plain = api.post("/v1/windows", content=_raw(walk[0], "plain"), headers=JSON)
    assert _result(resp) == _result(plain)


@pytest.mark.parametrize("encode", [zlib.compress, _raw_deflate])
@pytest.mark.parametrize("first", [1, 2, 3])
def test_deflate_whose_first_chunk_is_short(api: AppClient, walk: list[Window],
                                            encode: Callable[[bytes], bytes],
                                            first: int) -> None:
    """A zlib header is 2 bytes: a 1-byte first chunk must not pass for raw deflate."""
    body = encode(_raw(walk[0], f"short{first}"))

    async def pieces() -> AsyncIterator[bytes]:
        yield body[:first]
        yield body[first:]

    resp = api.post("/v1/windows", content=pieces(),
                    headers=JSON | {"content-encoding": "deflate"})
    plain = api.post("/v1/windows", content=_raw(walk[0], "plain"), headers=JSON)
    assert _result(resp) == _result(plain)


def test_a_byte_order_mark_is_skipped(api: AppClient, walk: list[Window]) -> None:
    resp = api.post("/v1/windows", content=b"\xef\xbb\xbf" + _raw(walk[0], "bom"), headers=JSON)
    assert resp.status_code == 200, resp.text


def _problem(resp: Any, status: int, field: str) -> dict[str, Any]:
    assert resp.status_code == status, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = resp.json()
    assert body["status"] == status and body["field"] == field, body
    return body


def _nothing_stored(api: AppClient, window: Window, recording: str) -> None:
    resp = api.get(f"/v1/recordings/{window.robot_id}/{recording}/tracks")
    assert resp.status_code == 404, resp.text


@pytest.mark.parametrize("coding", ["br", "zstd", "compress", "gzip, br"])
def test_another_coding_is_415_naming_the_ones_taken(api: AppClient, walk: list[Window],
                                                     coding: str) -> None:
    resp = api.post("/v1/windows", content=_raw(walk[0], "enc"),
                    headers=JSON | {"content-encoding": coding})
    body = _problem(resp, 415, "content-encoding")
    assert repr(coding) in body["detail"] and "gzip, deflate" in body["detail"]
    assert resp.headers["accept-encoding"] == "gzip, deflate"
    _nothing_stored(api, walk[0], "enc")
    assert api.get("/healthz", headers={"content-encoding": coding}).status_code == 200


def test_a_bomb_stops_at_the_body_limit(make_client: Make, walk: list[Window]) -> None:
    api = make_client(create_app(GatewaySettings(max_body_bytes=200_000)))
    raw = _raw(walk[0], "bomb")
    assert len(raw) < 200_000
    ok = api.post("/v1/windows", content=gzip.compress(raw),
                  headers=JSON | {"content-encoding": "gzip"})
    assert ok.status_code == 200, ok.text
    padded = raw[:-1] + b" " * 50_000_000 + b"}"  # valid JSON, 50 MB decoded, ~50 KB sent
    bomb = gzip.compress(padded, 9)
    assert len(bomb) < 200_000
    resp = api.post("/v1/windows", content=bomb, headers=JSON | {"content-encoding": "gzip"})
    body = _problem(resp, 413, "body")
    assert body["limit"] == "PGG_MAX_BODY_BYTES"
    assert body["detail"] == "decoded request body exceeds PGG_MAX_BODY_BYTES=200000 bytes"


@pytest.mark.parametrize(("coding", "body", "reason"), [
    ("gzip", lambda d: gzip.compress(d)[:-20], "the gzip stream ends early"),
    ("gzip", lambda d: b"not gzip at all " + d, "not valid gzip data"),
    ("gzip", lambda d: gzip.compress(d)[:100] + b"\xff" * 64 + gzip.compress(d)[164:],
     "not valid gzip data"),
    ("deflate", lambda d: zlib.compress(d) + b"trailing", "bytes after the end of the deflate"),
    ("gzip", lambda d: gzip.compress(d) + b"trailing", "not valid gzip data"),
])
def test_a_body_that_does_not_decode_is_422(api: AppClient, walk: list[Window], coding: str,
                                           body: Callable[[bytes], bytes], reason: str) -> None:
    resp = api.post("/v1/windows", content=body(_raw(walk[0], "broken")),
                    headers=JSON | {"content-encoding": coding})
    problem = _problem(resp, 422, "body")
    assert problem["detail"].startswith("body: ") and reason in problem["detail"], problem
    _nothing_stored(api, walk[0], "broken")


def test_a_coded_body_that_decodes_to_nothing_is_a_missing_body(api: AppClient) -> None:
    resp = api.post("/v1/windows", content=gzip.compress(b""),
                    headers=JSON | {"content-encoding": "gzip"})
    assert _problem(resp, 422, "body")["detail"] == "body: Field required"
    empty = api.post("/v1/windows", content=b"", headers=JSON | {"content-encoding": "gzip"})
    assert _problem(empty, 422, "body")["detail"] == "body: Field required"


def test_a_map_can_be_uploaded_gzipped(api: AppClient) -> None:
    before = api.get("/v1/maps").json()
    data = gzip.decompress(BUNDLED_MAP.read_bytes())  # the bundled map is gzipped OSM XML
    resp = api.request("PUT", "/v1/maps", params={"format": "osm"}, content=gzip.compress(data),
                       headers={"content-encoding": "gzip"})
    assert resp.status_code == 200, resp.text
    assert resp.json()["buildings"] == before["buildings"]
    assert resp.json()["source"] == "PUT /v1/maps (osm)"  # not the temporary file
    assert before["source"].endswith("vaduz_centre.osm.gz")
