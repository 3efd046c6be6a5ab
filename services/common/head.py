"""``HEAD`` answered wherever ``GET`` is (RFC 9110 9.3.2), for every pgg service (pure ASGI).

FastAPI routes declared with ``@app.get`` take ``GET`` alone, so a load balancer's or
monitor's ``HEAD /healthz`` was 405. Rather than declaring ``HEAD`` on every route (each
would become an operation of its own in the OpenAPI document), a ``HEAD`` request is run
as its ``GET`` and its body dropped: the same status and headers, ``Content-Length``
included. Where no route takes ``GET`` the router's 404 or 405 stands (without a body).
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send


class HeadAsGet:
    """Serve ``HEAD`` as ``GET`` without the body.

    The routes see method ``GET``; middleware outside this one (the metrics) still sees
    ``HEAD`` and the route the request matched.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return
        inner = dict(scope, method="GET")

        async def headers_only(message: Message) -> None:
            if message["type"] == "http.response.body":
                message = {"type": "http.response.body", "body": b"",
                           "more_body": message.get("more_body", False)}
            await send(message)

        try:
            await self.app(inner, receive, headers_only)
        finally:
            if "route" in inner:  # the router marks the copy: the metrics outside want it
                scope["route"] = inner["route"]
