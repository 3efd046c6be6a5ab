"""Load shedding: at most ``PGG_MAX_INFLIGHT`` windows in the gateway at once.

Each window in flight holds its parsed body (about 0.5 MB for a window of 600
detections) and waits for the same CPU as the others; a gateway with remote stages
keeps reading new windows while earlier ones wait on the grounding service (1,000
robots' streams at once, ``bench/burst.py``: 957 MB without a limit, 475 MB at 128).
REST and gRPC windows share one count.

* **REST** (``POST /v1/windows``) and **unary gRPC**: a window takes its slot once its
  body has arrived (a slow upload holds none) and before it is parsed; past the limit
  it is refused: 503 problem+json (``urn:pgg:problem:overloaded``, ``Retry-After: 1``),
  gRPC ``UNAVAILABLE``. A client retries it before sending that recording's next
  window (a later ``seq`` applied first makes the retry a late 409).
* **gRPC streams** wait for a slot instead: refusing a stream's message while its next
  one is applied would lose it for good, and a waiting stream is not read further, so
  HTTP/2 flow control holds the robot back.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager, contextmanager

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from pgg.errors import InvalidInput, Overloaded
from services.common.limits import route_path

WINDOWS_ROUTE = ("POST", "/v1/windows")


class InflightLimit:
    """A count of the windows in flight, refusing or queueing past ``limit`` (one
    event loop).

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
        self._waiters: deque[asyncio.Future[None]] = deque()

    def acquire(self) -> None:
        """Take a slot now; :meth:`release` gives it back.

        Raises:
            Overloaded: ``limit`` windows are in flight already (or streams wait).
        """
        if self.current >= self.limit or self._waiters:
            exc = Overloaded(f"the gateway holds {self.current} windows, its limit "
                             f"(PGG_MAX_INFLIGHT={self.limit}); retry shortly")
            if self._on_refused is not None:
                self._on_refused(exc)
            raise exc
        self.current += 1

    async def wait(self) -> None:
        """Take a slot, waiting (first come, first served) while none is free."""
        if self.current < self.limit and not self._waiters:
            self.current += 1
            return
        waiter: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append(waiter)
        try:
            await waiter  # release() hands its slot over: current stays counted
        except asyncio.CancelledError:
            if waiter.done() and not waiter.cancelled():
                self.release()  # handed over just as the wait was cancelled
            elif waiter in self._waiters:
                self._waiters.remove(waiter)
            raise

    def release(self) -> None:
        """Give a slot back, to the longest-waiting stream if one waits."""
        while self._waiters:
            waiter = self._waiters.popleft()
            if not waiter.done():
                waiter.set_result(None)
                return
        self.current -= 1

    @contextmanager
    def slot(self) -> Iterator[None]:
        """Hold one slot for the ``with`` block (:meth:`acquire`)."""
        self.acquire()
        try:
            yield
        finally:
            self.release()

    @asynccontextmanager
    async def waited_slot(self) -> AsyncIterator[None]:
        """Hold one slot for the ``async with`` block, waiting for it (:meth:`wait`)."""
        await self.wait()
        try:
            yield
        finally:
            self.release()


class InflightMiddleware:
    """ASGI middleware holding a slot of ``limit`` for each ``POST /v1/windows`` from
    when its body has arrived until its response is sent. Refused, the route's body
    read raises :class:`~pgg.errors.Overloaded`, answered as the 503 problem (and
    timed and counted by the metrics like any other answer)."""

    def __init__(self, app: ASGIApp, limit: InflightLimit) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (scope["type"] != "http"
                or (scope.get("method"), route_path(scope)) != WINDOWS_ROUTE):
            await self.app(scope, receive, send)
            return
        held = False

        async def counted() -> Message:
            nonlocal held
            message = await receive()
            if (message["type"] == "http.request" and not message.get("more_body", False)
                    and not held):
                self.limit.acquire()  # Overloaded -> the 503 problem
                held = True
            return message

        try:
            await self.app(scope, counted, send)
        finally:
            if held:
                self.limit.release()
