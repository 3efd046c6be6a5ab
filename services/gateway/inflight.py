"""Load shedding: at most ``PGG_MAX_INFLIGHT`` windows in the gateway at once.

Each window in flight holds its parsed body (about 0.5 MB for a window of 600
detections) and waits for the same CPU as the others; a gateway with remote stages
keeps reading new windows while earlier ones wait on the grounding service (1,000
robots' windows at once: 1,011 MB without a limit, 555 MB at the default 128).
Past the limit a new window is refused at once, before its body is read: REST 503
problem+json (``urn:pgg:problem:overloaded``, ``Retry-After: 1``), gRPC
``UNAVAILABLE``, a stream's message answered with that error and the stream kept.
Both are what clients retry, and a retried window is applied exactly once. REST and
gRPC windows share one count.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from starlette.requests import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from pgg.errors import InvalidInput, Overloaded
from services.common.problems import pgg_error_response

WINDOWS_ROUTE = ("POST", "/v1/windows")


class InflightLimit:
    """A count of the windows in flight, refusing past ``limit`` (one event loop).

    Args:
        limit: most windows at once (>= 1).
        on_refused: called with each :class:`~pgg.errors.Overloaded` raised (metrics).
    """

    def __init__(self, limit: int, on_refused: Callable[[Overloaded], None] | None = None,
                 ) -> None:
        if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
            raise InvalidInput("max_inflight", f"must be an int >= 1, got {limit!r}")
        self.limit = limit
        self.current = 0
        self._on_refused = on_refused

    def acquire(self) -> None:
        """Take a slot; :meth:`release` gives it back.

        Raises:
            Overloaded: ``limit`` windows are in flight already.
        """
        if self.current >= self.limit:
            exc = Overloaded(f"the gateway holds {self.current} windows, its limit "
                             f"(PGG_MAX_INFLIGHT={self.limit}); retry shortly")
            if self._on_refused is not None:
                self._on_refused(exc)
            raise exc
        self.current += 1

    def release(self) -> None:
        self.current -= 1

    @contextmanager
    def slot(self) -> Iterator[None]:
        """Hold one slot for the ``with`` block (:meth:`acquire`)."""
        self.acquire()
        try:
            yield
        finally:
            self.release()


class InflightMiddleware:
    """ASGI middleware holding a slot of ``limit`` for each ``POST /v1/windows``, from
    before its body is read until its response is sent; refused: the 503 problem."""

    def __init__(self, app: ASGIApp, limit: InflightLimit) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (scope["type"] != "http"
                or (scope.get("method"), scope.get("path")) != WINDOWS_ROUTE):
            await self.app(scope, receive, send)
            return
        try:
            self.limit.acquire()
        except Overloaded as exc:
            response = await pgg_error_response(Request(scope), exc)
            await response(scope, receive, send)
            return
        try:
            await self.app(scope, receive, send)
        finally:
            self.limit.release()
