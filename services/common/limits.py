"""Request body limits, enforced before the body is parsed (pure ASGI, no buffering)."""

from __future__ import annotations

from collections.abc import Mapping

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.common.problems import BodyTooLarge


class BodyLimitMiddleware:
    """Reject bodies over a limit with 413 (via :class:`BodyTooLarge` and its handler).

    A declared ``content-length`` over the limit fails before anything is read;
    a chunked body fails as soon as the running count passes it.

    Args:
        app: the wrapped ASGI app.
        limit_bytes: default limit.
        limit_name: the setting named in the error, e.g. ``PGG_MAX_BODY_BYTES``.
        overrides: exact path -> (limit_bytes, limit_name) for routes with their own limit.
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
        limit, name = self.overrides.get(scope["path"], self.limit)
        declared = dict(scope.get("headers", ())).get(b"content-length", b"")
        if declared.isdigit() and int(declared) > limit:
            too_large = BodyTooLarge(name, limit)

            async def refuse() -> Message:
                raise too_large

            await self.app(scope, refuse, send)
            return
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(name, limit)
            return message

        await self.app(scope, counted, send)
