"""A synchronous client over an in-process ASGI app (for the service tests).

Starlette's TestClient warns about httpx (and warnings are errors here), so this
drives ``httpx.ASGITransport`` on its own event loop and runs the app's lifespan.
"""

from __future__ import annotations

import asyncio
import sys
from contextlib import AbstractAsyncContextManager
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:  # `services` is not in the editable install made before it
    sys.path.insert(0, str(ROOT))

from fastapi import FastAPI  # noqa: E402


class AppClient:
    """Blocking calls into an ASGI app (lifespan started on enter, stopped on close)."""

    def __init__(self, app: FastAPI) -> None:
        self.app = app
        self.loop = asyncio.new_event_loop()
        self._life: AbstractAsyncContextManager[Any] = app.router.lifespan_context(app)
        self.loop.run_until_complete(self._life.__aenter__())
        self.client = httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                        base_url="http://testserver")

    def request(self, method: str, url: str, **kw: Any) -> httpx.Response:
        return self.loop.run_until_complete(self.client.request(method, url, **kw))

    def get(self, url: str, **kw: Any) -> httpx.Response:
        return self.request("GET", url, **kw)

    def post(self, url: str, **kw: Any) -> httpx.Response:
        return self.request("POST", url, **kw)

    def run(self, coro: Any) -> Any:
        return self.loop.run_until_complete(coro)

    def close(self) -> None:
        self.loop.run_until_complete(self.client.aclose())
        self.loop.run_until_complete(self._life.__aexit__(None, None, None))
        self.loop.close()
