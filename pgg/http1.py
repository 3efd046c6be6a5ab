"""A small keep-alive HTTP/1.1 client over asyncio streams, for the stage hops.

The gateway makes two calls to stage services per window on a LAN or loopback,
each carrying tens of KiB of JSON. httpx spent most of the gateway's CPU on them
under load (URL handling, auth and redirect layers, and a connection pool that
scans every connection on every request). This client does only what those hops
need: ``http://`` URLs, a request with a ``content-length`` body, a response read
by ``content-length``, ``chunked`` or to the end of the stream; one connection
per request in flight, reused while the server keeps it alive; an idle
connection the server has closed is replaced and the request sent again (stage
calls are pure functions of their body, so a repeat is harmless).

Errors: :class:`Http1Error` for a connection that cannot be made, breaks, times
out or answers with something that is not HTTP/1.1.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping
from dataclasses import dataclass
from urllib.parse import urlencode, urlsplit

#: Longest status line plus headers accepted (bytes).
MAX_HEAD_BYTES = 64 * 1024


class Http1Error(Exception):
    """The request failed below HTTP: connect, send, receive, timeout or framing."""


@dataclass(frozen=True)
class Http1Response:
    """A response: status code, reason phrase, lower-cased headers and the body."""

    status_code: int
    reason: str
    headers: dict[str, str]
    content: bytes


class _Conn:
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    def close(self) -> None:
        self.writer.close()


class Http1Pool:
    """Keep-alive connections to one ``http://host:port[/base]`` server.

    Args:
        url: the server's base URL (``http`` only; paths are appended to its path).
        timeout_s: limit on one request, connect to last body byte (s).
        max_idle: most idle connections kept for reuse.

    Raises:
        ValueError: ``url`` is not ``http://`` with a host.
    """

    def __init__(self, url: str, *, timeout_s: float = 10.0, max_idle: int = 256) -> None:
        parts = urlsplit(url)
        if parts.scheme != "http" or not parts.hostname:
            raise ValueError(f"need an http:// URL with a host, got {url!r}")
        self.host = parts.hostname
        self.port = parts.port or 80
        self.base = parts.path.rstrip("/")
        self._host_header = parts.netloc.encode("latin-1")
        self.timeout_s = timeout_s
        self._idle: list[_Conn] = []
        self._max_idle = max_idle

    async def request(self, method: str, path: str, body: bytes | None = None,
                      headers: Mapping[str, str] | None = None,
                      params: Mapping[str, str] | None = None) -> Http1Response:
        """Send one request and read its response.

        Raises:
            Http1Error: the connection failed, broke or timed out, or the answer
                was not an HTTP/1.1 response.
        """
        target = self.base + path + (f"?{urlencode(dict(params))}" if params else "")
        lines = [f"{method} {target} HTTP/1.1".encode("latin-1"),
                 b"host: " + self._host_header]
        data = body or b""
        if body is not None or method in ("POST", "PUT", "PATCH"):
            lines.append(b"content-length: %d" % len(data))
        lines += [f"{k}: {v}".encode("latin-1") for k, v in (headers or {}).items()]
        message = b"\r\n".join(lines) + b"\r\n\r\n" + data
        try:
            async with asyncio.timeout(self.timeout_s):
                return await self._send(method, message)
        except TimeoutError as exc:
            raise Http1Error(f"no complete answer within {self.timeout_s:g} s") from exc

    async def _send(self, method: str, message: bytes) -> Http1Response:
        while self._idle:
            conn = self._idle.pop()
            try:
                return await self._exchange(conn, method, message)
            except _Stale:
                conn.close()  # closed by the server while idle: take another one
        try:
            reader, writer = await asyncio.open_connection(self.host, self.port)
        except OSError as exc:
            raise Http1Error(f"cannot connect: {type(exc).__name__}: {exc}") from exc
        try:
            return await self._exchange(_Conn(reader, writer), method, message, fresh=True)
        except _Stale as exc:
            raise Http1Error("the connection closed before an answer") from exc

    async def _exchange(self, conn: _Conn, method: str, message: bytes,
                        fresh: bool = False) -> Http1Response:
        try:
            conn.writer.write(message)
            await conn.writer.drain()
            try:
                head = await conn.reader.readuntil(b"\r\n\r\n")
            except asyncio.IncompleteReadError as exc:
                if not exc.partial:
                    raise _Stale from exc  # nothing came back: the peer had closed
                raise Http1Error("the answer ended inside its headers") from exc
            status, reason, headers = _parse_head(head)
            keep = headers.get("connection", "").lower() != "close"
            if method == "HEAD" or status in (204, 304) or 100 <= status < 200:
                content = b""
            elif "chunked" in headers.get("transfer-encoding", "").lower():
                content = await _read_chunked(conn.reader)
            elif "content-length" in headers:
                try:
                    length = int(headers["content-length"])
                except ValueError as exc:
                    raise Http1Error("a content-length that is not a number") from exc
                if length < 0:
                    raise Http1Error("a negative content-length")
                content = await conn.reader.readexactly(length)
            else:
                content, keep = await conn.reader.read(), False
        except _Stale:
            if fresh:
                conn.close()
            raise
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError) as exc:
            conn.close()
            if isinstance(exc, ConnectionError) and not fresh:
                raise _Stale from exc
            raise Http1Error(f"{type(exc).__name__}: {exc}") from exc
        except BaseException:
            conn.close()  # a timeout or a framing error: the stream is out of step
            raise
        if keep and len(self._idle) < self._max_idle:
            self._idle.append(conn)
        else:
            conn.close()
        return Http1Response(status, reason, headers, content)

    async def aclose(self) -> None:
        """Close the idle connections."""
        idle, self._idle = self._idle, []
        for conn in idle:
            conn.close()


class _Stale(Exception):
    """A reused connection turned out closed before any answer came."""


def _parse_head(head: bytes) -> tuple[int, str, dict[str, str]]:
    if len(head) > MAX_HEAD_BYTES:
        raise Http1Error(f"response headers longer than {MAX_HEAD_BYTES} bytes")
    lines = head.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ", 2)
    if len(parts) < 2 or not parts[0].startswith("HTTP/1.") or not parts[1].isdigit():
        raise Http1Error(f"not an HTTP/1.1 status line: {lines[0][:80]!r}")
    headers: dict[str, str] = {}
    for line in lines[1:]:
        if not line:
            continue
        name, sep, value = line.partition(":")
        if not sep:
            raise Http1Error(f"a header line without ':': {line[:80]!r}")
        headers[name.strip().lower()] = value.strip()
    return int(parts[1]), parts[2] if len(parts) > 2 else "", headers


async def _read_chunked(reader: asyncio.StreamReader) -> bytes:
    chunks: list[bytes] = []
    while True:
        line = await reader.readuntil(b"\r\n")
        try:
            size = int(line.split(b";", 1)[0].strip(), 16)
        except ValueError as exc:
            raise Http1Error(f"a bad chunk size line: {line[:40]!r}") from exc
        if size == 0:
            while (await reader.readuntil(b"\r\n")) != b"\r\n":
                pass  # trailers
            return b"".join(chunks)
        chunks.append(await reader.readexactly(size))
        if await reader.readexactly(2) != b"\r\n":
            raise Http1Error("a chunk not followed by CRLF")
