"""pgg.http1: the stage hops' HTTP/1.1 client against scripted servers on loopback."""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Awaitable, Callable

import pytest

from pgg.errors import InvalidInput, UpstreamUnavailable
from pgg.http1 import Http1Error, Http1Pool
from pgg.stage_clients import RemoteStage

Handler = Callable[[asyncio.StreamReader, asyncio.StreamWriter, dict[str, object]],
                   Awaitable[None]]


async def _read_request(reader: asyncio.StreamReader) -> tuple[str, dict[str, str], bytes]:
    head = (await reader.readuntil(b"\r\n\r\n")).decode("latin-1").split("\r\n")
    headers = {k.lower(): v.strip() for k, _, v in (h.partition(":") for h in head[1:] if h)}
    body = await reader.readexactly(int(headers.get("content-length", "0")))
    return head[0], headers, body


def _answer(body: bytes, status: str = "200 OK", extra: str = "") -> bytes:
    return (f"HTTP/1.1 {status}\r\ncontent-length: {len(body)}\r\n{extra}\r\n").encode() + body


async def _serve(handler: Handler, test: Callable[[str, dict[str, object]], Awaitable[None]],
                 ) -> dict[str, object]:
    """Run ``test(url, seen)`` against a server whose connections ``handler`` runs."""
    seen: dict[str, object] = {"connections": 0, "requests": []}

    async def on_conn(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        seen["connections"] = int(seen["connections"]) + 1  # type: ignore[call-overload]
        try:
            await handler(reader, writer, seen)
        except (asyncio.IncompleteReadError, ConnectionError):
            pass
        finally:
            writer.close()

    server = await asyncio.start_server(on_conn, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    async with server:
        await test(f"http://127.0.0.1:{port}/base", seen)
    return seen


async def _echo_forever(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                        seen: dict[str, object]) -> None:
    while True:
        line, headers, body = await _read_request(reader)
        seen["requests"].append((line, headers, body))  # type: ignore[attr-defined]
        writer.write(_answer(json.dumps({"line": line, "n": len(body)}).encode()))
        await writer.drain()


def test_keep_alive_reuses_one_connection_and_sends_the_request_as_given() -> None:
    async def test(url: str, seen: dict[str, object]) -> None:
        pool = Http1Pool(url)
        for _ in range(3):
            out = await pool.request("POST", "/v1/ground", b"x" * 70000,
                                     {"content-type": "application/json"}, {"format": "osm"})
            assert out.status_code == 200 and out.reason == "OK"
            assert json.loads(out.content) == {"line": "POST /base/v1/ground?format=osm HTTP/1.1",
                                               "n": 70000}
        got = await pool.request("GET", "/healthz")
        assert json.loads(got.content)["line"] == "GET /base/healthz HTTP/1.1"
        await pool.aclose()

    seen = asyncio.run(_serve(_echo_forever, test))
    assert seen["connections"] == 1
    _line, headers, body = seen["requests"][0]  # type: ignore[index]
    assert headers["content-type"] == "application/json" and headers["content-length"] == "70000"
    assert headers["host"].startswith("127.0.0.1:") and body == b"x" * 70000


def test_concurrent_requests_get_a_connection_each_then_reuse_them() -> None:
    async def test(url: str, seen: dict[str, object]) -> None:
        pool = Http1Pool(url)
        await asyncio.gather(*(pool.request("POST", "/a", b"1") for _ in range(5)))
        await asyncio.gather(*(pool.request("POST", "/a", b"1") for _ in range(5)))
        await pool.aclose()

    assert asyncio.run(_serve(_echo_forever, test))["connections"] == 5


def test_chunked_and_read_to_close_bodies() -> None:
    async def handler(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                      seen: dict[str, object]) -> None:
        await _read_request(reader)
        writer.write(b"HTTP/1.1 200 OK\r\ntransfer-encoding: chunked\r\n\r\n"
                     b"5;ext=1\r\nhello\r\n6\r\n world\r\n0\r\ntrailer: x\r\n\r\n")
        await _read_request(reader)
        writer.write(b"HTTP/1.1 200 OK\r\n\r\nuntil the end")
        await writer.drain()

    async def test(url: str, seen: dict[str, object]) -> None:
        pool = Http1Pool(url)
        assert (await pool.request("GET", "/")).content == b"hello world"
        assert (await pool.request("GET", "/")).content == b"until the end"
        assert (await pool.request("GET", "/")).content == b"hello world"  # a new connection
        await pool.aclose()

    assert asyncio.run(_serve(handler, test))["connections"] == 2


def test_an_idle_connection_the_server_closed_is_replaced() -> None:
    async def one_then_close(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                             seen: dict[str, object]) -> None:
        await _read_request(reader)
        writer.write(_answer(b"ok"))  # keep-alive promised, then closed while idle
        await writer.drain()

    async def test(url: str, seen: dict[str, object]) -> None:
        pool = Http1Pool(url)
        for _ in range(3):
            assert (await pool.request("POST", "/", b"{}")).content == b"ok"
            await asyncio.sleep(0.05)  # the server's close arrives
        await pool.aclose()

    assert asyncio.run(_serve(one_then_close, test))["connections"] == 3


def test_connection_close_is_honoured() -> None:
    async def handler(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                      seen: dict[str, object]) -> None:
        await _read_request(reader)
        writer.write(_answer(b"bye", extra="connection: close\r\n"))
        await writer.drain()
        await asyncio.sleep(1.0)  # the client, not this server, must close it

    async def test(url: str, seen: dict[str, object]) -> None:
        pool = Http1Pool(url)
        assert (await pool.request("GET", "/")).content == b"bye"
        assert (await pool.request("GET", "/")).content == b"bye"
        await pool.aclose()

    assert asyncio.run(_serve(handler, test))["connections"] == 2


@pytest.mark.parametrize(("reply", "message"), [
    (b"SMTP ready\r\n\r\n", "not an HTTP/1.1 status line"),
    (b"HTTP/1.1 200 OK\r\ncontent-length: 10\r\n\r\nshort", "IncompleteReadError"),
    (b"HTTP/1.1 200 OK\r\ncontent-length: ten\r\n\r\n", "not a number"),
    (b"HTTP/1.1 200 OK\r\nbroken header\r\n\r\n", "without ':'"),
    (b"HTTP/1.1 200 OK\r\ntransfer-encoding: chunked\r\n\r\nzz\r\n", "chunk size"),
    (b"HTTP/1.1 200 OK\r\ncontent", "inside its headers"),
])
def test_broken_answers_are_errors(reply: bytes, message: str) -> None:
    async def handler(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                      seen: dict[str, object]) -> None:
        await _read_request(reader)
        writer.write(reply)
        await writer.drain()

    async def test(url: str, seen: dict[str, object]) -> None:
        with pytest.raises(Http1Error, match=message):
            await Http1Pool(url).request("POST", "/", b"{}")

    asyncio.run(_serve(handler, test))


def test_a_silent_server_times_out() -> None:
    async def silent(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                     seen: dict[str, object]) -> None:
        await asyncio.sleep(5.0)

    async def test(url: str, seen: dict[str, object]) -> None:
        with pytest.raises(Http1Error, match=r"within 0\.2 s"):
            await Http1Pool(url, timeout_s=0.2).request("GET", "/")

    asyncio.run(_serve(silent, test))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_refused_connection_and_bad_urls() -> None:
    url = f"http://127.0.0.1:{_free_port()}"
    with pytest.raises(Http1Error, match="cannot connect"):
        asyncio.run(Http1Pool(url).request("GET", "/"))
    for bad in ("https://example.org", "ftp://x", "http://"):
        with pytest.raises(ValueError, match="http:// URL"):
            Http1Pool(bad)


def test_remote_stage_maps_problems_and_failures_through_the_pool() -> None:
    async def problem(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                      seen: dict[str, object]) -> None:
        await _read_request(reader)
        body = json.dumps({"type": "about:blank", "status": 422, "field": "frames[0].t_s",
                           "detail": "frames[0].t_s: must be finite"}).encode()
        writer.write(_answer(body, "422 Unprocessable Entity",
                             "content-type: application/problem+json\r\n"))
        await writer.drain()

    async def test(url: str, seen: dict[str, object]) -> None:
        stage = RemoteStage("grounding", url)
        with pytest.raises(InvalidInput) as err:
            await stage.call("POST", "/v1/ground", b"{}")
        assert err.value.field == "frames[0].t_s" and "must be finite" in str(err.value)
        await stage.close()

    asyncio.run(_serve(problem, test))
    url = f"http://127.0.0.1:{_free_port()}"
    with pytest.raises(UpstreamUnavailable, match=f"grounding stage at {url}: cannot connect"):
        asyncio.run(RemoteStage("grounding", url).call("GET", "/healthz"))
