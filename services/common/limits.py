"""Request body limits and content codings, enforced as the body streams in (pure ASGI).

A body sent with ``Content-Encoding: gzip`` or ``deflate`` (a robot on a thin link
compresses its 60-90 KiB windows about 8:1) is decoded here, chunk by chunk, so
every route sees plain bytes; the limit then holds for the wire bytes and again
for the decoded ones, so a small bomb cannot inflate past it.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from pgg.errors import InvalidInput
from services.common.problems import BodyTooLarge, UnsupportedEncoding

#: ``Content-Encoding`` values decoded, with the zlib window bits that read them:
#: gzip (RFC 1952) and deflate, which HTTP means as zlib-wrapped (RFC 1950; a raw
#: deflate stream, which some clients send instead, is read too).
DECODED = {"gzip": zlib.MAX_WBITS | 16, "x-gzip": zlib.MAX_WBITS | 16,
           "deflate": zlib.MAX_WBITS}
IDENTITY = ("", "identity")
ACCEPTED = "gzip, deflate"
"""The ``Accept-Encoding`` a 415 answers with."""


def _zlib_header(data: bytes) -> bool:
    """Whether ``data`` starts with a zlib header (RFC 1950: CM 8, FCHECK)."""
    return len(data) >= 2 and data[0] & 0x0F == 8 and ((data[0] << 8) | data[1]) % 31 == 0


class _Decoder:
    """One coded body's streaming decoder, bounded by ``limit`` decoded bytes.

    gzip may hold several members one after another (``cat a.gz b.gz``); each is
    decoded in turn. Trailing NUL padding is ignored, other trailing bytes are not.
    """

    def __init__(self, coding: str, limit: int, limit_name: str) -> None:
        self.coding = coding
        self.limit, self.limit_name = limit, limit_name
        self.out = 0
        self._z = zlib.decompressobj(DECODED[coding])
        self._started = False
        self._head = b""  # deflate: the first byte, until a second tells zlib from raw

    def _too_large(self) -> BodyTooLarge:
        return BodyTooLarge(self.limit_name, self.limit, decoded=True)

    def feed(self, chunk: bytes, *, last: bool) -> bytes:
        """The decoded bytes of the next ``chunk`` (``last``: the body ends with it)."""
        if chunk and not self._started:
            if self.coding == "deflate" and len(self._head + chunk) < 2 and not last:
                self._head += chunk  # a zlib header is 2 bytes: wait for the second
                return b""
            chunk, self._head = self._head + chunk, b""
            self._started = True
            if self.coding == "deflate" and not _zlib_header(chunk):
                self._z = zlib.decompressobj(-zlib.MAX_WBITS)  # raw deflate, no zlib header
        parts: list[bytes] = []
        try:
            while chunk:
                part = self._z.decompress(chunk, self.limit - self.out + 1)
                self.out += len(part)
                if self.out > self.limit or self._z.unconsumed_tail:
                    raise self._too_large()
                parts.append(part)
                chunk = self._z.unused_data if self._z.eof else b""
                if not chunk.strip(b"\0"):
                    break  # all consumed, or NUL padding after the end
                if self.coding == "deflate":
                    raise InvalidInput("body", "bytes after the end of the deflate stream")
                self._z = zlib.decompressobj(DECODED[self.coding])  # the next gzip member
            if last and self._started:
                tail = self._z.flush()
                self.out += len(tail)
                if self.out > self.limit:
                    raise self._too_large()
                parts.append(tail)
        except zlib.error as exc:
            raise InvalidInput("body", f"not valid {self.coding} data ({exc})") from exc
        if last and self._started and not self._z.eof:
            raise InvalidInput("body", f"the {self.coding} stream ends early (a truncated body)")
        return b"".join(parts)


def route_path(scope: Scope) -> str:
    """The request path without the app's ``root_path`` (as Starlette routes it: behind
    a proxy that mounts the API under a prefix, ``uvicorn --root-path``, the ASGI
    ``path`` carries the prefix)."""
    path: str = scope.get("path", "")
    root: str = scope.get("root_path", "")
    return path[len(root):] if root and path.startswith(root) else path


class BodyLimitMiddleware:
    """Reject bodies over a limit with 413 (via :class:`BodyTooLarge` and its handler), and
    decode ``gzip`` / ``deflate`` bodies (any other coding: 415, ``Accept-Encoding`` says
    which are taken).

    A declared ``content-length`` over the limit fails before anything is read;
    a chunked body fails as soon as the running count passes it; a coded body also
    as soon as its decoded bytes do. A coded body that does not decode is 422 at
    ``body``.

    Args:
        app: the wrapped ASGI app.
        limit_bytes: default limit.
        limit_name: the setting named in the error, e.g. ``PGG_MAX_BODY_BYTES``.
        overrides: exact route path (without ``root_path``) -> (limit_bytes,
            limit_name) for routes with their own limit.
    """

    def __init__(self, app: ASGIApp, limit_bytes: int, limit_name: str = "PGG_MAX_BODY_BYTES",
                 overrides: Mapping[str, tuple[int, str]] | None = None) -> None:
        self.app = app
        self.limit = (limit_bytes, limit_name)
        self.overrides = dict(overrides or {})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit, name = self.overrides.get(route_path(scope), self.limit)
        headers = dict(scope.get("headers", ()))
        declared = headers.get(b"content-length", b"")
        coding = headers.get(b"content-encoding", b"").decode("latin-1").strip().lower()
        refused: Exception | None = None
        if declared.isdigit() and int(declared) > limit:
            refused = BodyTooLarge(name, limit)
        elif coding not in IDENTITY and coding not in DECODED:
            refused = UnsupportedEncoding(coding, ACCEPTED)
        if refused is not None:
            failure = refused

            async def refuse() -> Message:
                raise failure

            await self.app(scope, refuse, send)
            return
        decoder = _Decoder(coding, limit, name) if coding in DECODED else None
        inner = scope
        if decoder is not None:  # the routes see the decoded body, of unknown length
            inner = dict(scope, headers=[(k, v) for k, v in scope.get("headers", ())
                                         if k not in (b"content-encoding", b"content-length")])
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                body = message.get("body", b"")
                seen += len(body)
                if seen > limit:
                    raise BodyTooLarge(name, limit)
                if decoder is not None:
                    message = dict(message, body=decoder.feed(
                        body, last=not message.get("more_body", False)))
            return message

        try:
            await self.app(inner, counted, send)
        finally:
            if "route" in inner:  # the router marks the copy: the metrics outside want it
                scope["route"] = inner["route"]
