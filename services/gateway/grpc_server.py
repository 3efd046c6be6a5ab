"""The gRPC face of the gateway: service ``pgg.v1.Grounding`` plus health and reflection.

Thin like the REST routes: convert the proto request to the pydantic model
(:mod:`services.gateway.grpc_convert`), call the :class:`GroundingPipeline`,
convert back, and map errors through :data:`pgg.errors.ERROR_TABLE`:

- unary calls end with the table's status code, the details ``"<field>:
  <reason>"`` (the error's message) and trailing metadata ``pgg-error-title``
  and, for invalid input, ``pgg-error-field`` (and ``pgg-error-limit``, the setting
  a window exceeds where it exceeds one: problem+json's ``limit``); a call refused
  past the in-flight limit also carries ``grpc-retry-pushback-ms`` (the REST
  ``Retry-After``), which a client's gRPC retry policy honours;
- ``StreamWindows`` answers every window with a ``StreamResponse`` carrying
  either the result or an ``Error`` with the same code, title, message, field and
  limit, and keeps the stream open. Windows of one stream are grounded one
  after the other, in the order they arrive, so results come back in order
  and a robot's ``seq`` order is kept.

Requests arrive as bytes and are decoded here, not by gRPC: a message that does not
decode (invalid UTF-8 in a string from a C client, corrupt bytes) is
``INVALID_ARGUMENT`` (on a stream an ``Error``, the stream going on), and one over the
gateway's ``max_message_bytes`` (``PGG_MAX_BODY_BYTES``) is ``RESOURCE_EXHAUSTED``
naming that setting, per message too, up to twice the limit (gRPC's own receive
limit, past which the call ends). The health service follows the gateway's
readiness (``ready``) and says ``NOT_SERVING`` once the server stops.

Anything that is not a :class:`pgg.errors.PggError` is logged with its
traceback and reported as ``INTERNAL`` without its text.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, NoReturn, Protocol, TypeVar

import grpc
from google.protobuf.message import DecodeError, Message
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from pgg.errors import InvalidInput, Overloaded, PggError
from pgg.pipeline import FinalizeResult, Submitted
from pgg.schemas import Window
from pgg.state import RecordingKey
from services.gateway import grpc_convert
from services.gateway.inflight import InflightLimit
from services.gateway.metrics import GatewayMetrics
from services.gateway.pb import grounding_pb2, result_pb2

logger = logging.getLogger(__name__)

SERVICE_NAME: str = grounding_pb2.DESCRIPTOR.services_by_name["Grounding"].full_name
"""``"pgg.v1.Grounding"``: the name health checks and reflection know the service by."""

DUPLICATE_KEY = "pgg-duplicate"
"""Initial metadata of ``GroundWindow``: ``"true"`` when the result is the one stored for
a repeated ``window_id`` (nothing applied again), else ``"false"``."""

DEFAULT_MAX_MESSAGE_BYTES = 8 * 1024 * 1024
"""Largest message accepted (RESOURCE_EXHAUSTED above it); the REST default body limit."""

_INTERNAL_DETAILS = "internal error while grounding; the gateway log has the traceback"

MAX_QUEUE_S = 600.0
"""Longest a call may wait in gRPC's own queue for the server to take it (gRPC core's
``grpc.server_max_unrequested_time_in_server``: 30 s by default, past which it cancels
the call unseen). A burst of streams behind a busy event loop waits, as a stream
waits for an in-flight slot, instead of ending ``CANCELLED``."""

HEALTH_CHECK_S = 5.0
"""How often the health service's status follows the gateway's readiness."""

_M = TypeVar("_M", bound=Message)


class MessageTooLarge(InvalidInput):
    """A request over the gateway's message limit: ``RESOURCE_EXHAUSTED`` (REST's 413)."""

    title = "payload too large"
    grpc_code = grpc.StatusCode.RESOURCE_EXHAUSTED

    def __init__(self, size: int, limit: int) -> None:
        super().__init__("window", f"a message of {size} bytes exceeds PGG_MAX_BODY_BYTES "
                                   f"({limit} bytes)", limit="PGG_MAX_BODY_BYTES")
        self.size = size
        self.max_bytes = limit

    def __reduce__(self) -> Any:
        return (type(self), (self.size, self.max_bytes))


def _decode(data: bytes, message: type[_M], limit: int) -> _M | PggError:
    """``data`` as ``message``, or the error that says why it is none."""
    if len(data) > limit:
        return MessageTooLarge(len(data), limit)
    try:
        decoded: _M = message.FromString(data)
    except DecodeError as exc:
        return InvalidInput("request", f"the message does not decode as "
                                       f"{message.DESCRIPTOR.full_name}: {exc}")
    return decoded


def _status(error: PggError) -> grpc.StatusCode:
    if isinstance(error, MessageTooLarge):
        return error.grpc_code
    return grpc_convert.status_code(error)


def _error_message(error: PggError) -> grounding_pb2.Error:
    out = grpc_convert.error_to_proto(error)
    out.code = _status(error).name
    return out


class GroundingPipeline(Protocol):
    """What the gRPC service needs from :class:`pgg.pipeline.Pipeline`."""

    async def submit(self, window: Window) -> Submitted:
        """Ground one window, exactly once per ``window_id``."""
        ...

    async def finalize(self, key: RecordingKey) -> FinalizeResult:
        """RTS-smoothed speeds and final matches of every stored track of ``key``."""
        ...


def _internal(exc: Exception, what: str) -> PggError:
    logger.error("gRPC %s failed", what, exc_info=exc)
    return PggError(_INTERNAL_DETAILS)


def _trailers(error: PggError) -> tuple[tuple[str, str], ...]:
    trailers = [("pgg-error-title", error.title)]
    if isinstance(error, InvalidInput):
        trailers.append(("pgg-error-field", error.field))
        if error.limit is not None:
            trailers.append(("pgg-error-limit", error.limit))
    if isinstance(error, Overloaded):
        # gRPC's retry policy waits this long before its next attempt (gRFC A6);
        # REST's Retry-After
        trailers.append(("grpc-retry-pushback-ms", str(1000 * error.retry_after_s)))
    return tuple(trailers)


async def _abort(context: grpc.aio.ServicerContext, error: PggError) -> NoReturn:
    await context.abort(_status(error), error.message,
                        trailing_metadata=_trailers(error))
    raise AssertionError("ServicerContext.abort returned")  # it always raises


class GroundingService:
    """Implementation of ``pgg.v1.Grounding`` over a pipeline.

    Args:
        pipeline: the gateway's pipeline (local or remote stages, any state store).
        metrics: where windows are counted, as the REST route counts them; None: not.
    """

    def __init__(self, pipeline: GroundingPipeline,
                 metrics: GatewayMetrics | None = None,
                 inflight: InflightLimit | None = None,
                 max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES) -> None:
        self._pipeline = pipeline
        self._metrics = metrics
        self._inflight = inflight
        self._limit = max_message_bytes

    async def _ground(self, request: grounding_pb2.GroundWindowRequest, *,
                      wait: bool = False) -> tuple[result_pb2.GroundedResult, bool] | PggError:
        """The result and whether it is the one stored for a repeated ``window_id``.

        Past the gateway's in-flight limit a call is refused (:class:`Overloaded`) or,
        with ``wait`` (a stream's next window), waits for a slot.
        """
        if self._inflight is None:
            return await self._ground_held(request)
        if wait:
            async with self._inflight.waited_slot():
                return await self._ground_held(request)
        try:
            with self._inflight.slot():
                return await self._ground_held(request)
        except PggError as exc:  # Overloaded: refused before the window is converted
            return exc

    async def _ground_held(self, request: grounding_pb2.GroundWindowRequest) -> (
            tuple[result_pb2.GroundedResult, bool] | PggError):
        try:
            if not request.HasField("window"):
                raise InvalidInput("window", "the request carries no window")
            window = grpc_convert.window_from_proto(request.window)
            try:
                done = await self._pipeline.submit(window)
            except PggError as exc:
                if self._metrics is not None:
                    self._metrics.count_rejected(exc)
                raise
            if self._metrics is not None:
                self._metrics.count_window(done)
            return grpc_convert.result_to_proto(done.result), done.duplicate
        except PggError as exc:
            return exc
        except Exception as exc:
            return _internal(exc, f"window {request.window.window_id!r}")

    # The three method names are the proto's rpc names (hence noqa: N802).
    async def GroundWindow(  # noqa: N802
            self, data: bytes, context: grpc.aio.ServicerContext) -> result_pb2.GroundedResult:
        """Unary: one window in, its grounded result out; initial metadata
        ``pgg-duplicate`` says ``true`` for the result stored for a repeated
        ``window_id`` (REST's ``X-PGG-Duplicate``)."""
        request = _decode(data, grounding_pb2.GroundWindowRequest, self._limit)
        if isinstance(request, PggError):
            await _abort(context, request)
        outcome = await self._ground(request)
        if isinstance(outcome, PggError):
            await _abort(context, outcome)
        result, duplicate = outcome
        await context.send_initial_metadata(((DUPLICATE_KEY, str(duplicate).lower()),))
        return result

    async def StreamWindows(  # noqa: N802
            self, requests: AsyncIterator[bytes],
            context: grpc.aio.ServicerContext) -> AsyncIterator[grounding_pb2.StreamResponse]:
        """Bidirectional: one response per window, in order; errors do not end the stream."""
        async for data in requests:
            request = _decode(data, grounding_pb2.GroundWindowRequest, self._limit)
            if isinstance(request, PggError):  # no window to name
                yield grounding_pb2.StreamResponse(error=_error_message(request))
                continue
            # a stream waits for a slot: refusing this window while the next one is
            # applied would make its retry late
            outcome = await self._ground(request, wait=True)
            window_id = request.window.window_id
            if isinstance(outcome, PggError):
                yield grounding_pb2.StreamResponse(window_id=window_id,
                                                   error=_error_message(outcome))
            else:
                result, duplicate = outcome
                yield grounding_pb2.StreamResponse(window_id=window_id, result=result,
                                                   duplicate=duplicate)

    async def Finalize(  # noqa: N802
            self, data: bytes,
            context: grpc.aio.ServicerContext) -> grounding_pb2.FinalizeResponse:
        """The recording's RTS-smoothed speeds and final OSM matches."""
        request = _decode(data, grounding_pb2.FinalizeRequest, self._limit)
        if isinstance(request, PggError):
            await _abort(context, request)
        outcome: grounding_pb2.FinalizeResponse | PggError
        try:
            key = RecordingKey(request.robot_id, request.recording_id)
            outcome = grpc_convert.finalize_to_proto(await self._pipeline.finalize(key))
        except PggError as exc:
            outcome = exc
        except Exception as exc:
            outcome = _internal(exc, f"finalize of {request.robot_id!r}/{request.recording_id!r}")
        if isinstance(outcome, PggError):
            await _abort(context, outcome)
        return outcome

    def add_to(self, server: grpc.aio.Server) -> None:
        """Serve ``pgg.v1.Grounding`` on ``server`` with the requests as bytes (decoded by
        the methods), the responses serialized as the generated stubs do."""
        handlers = {
            "GroundWindow": grpc.unary_unary_rpc_method_handler(
                self.GroundWindow,
                response_serializer=result_pb2.GroundedResult.SerializeToString),
            "StreamWindows": grpc.stream_stream_rpc_method_handler(
                self.StreamWindows,
                response_serializer=grounding_pb2.StreamResponse.SerializeToString),
            "Finalize": grpc.unary_unary_rpc_method_handler(
                self.Finalize,
                response_serializer=grounding_pb2.FinalizeResponse.SerializeToString),
        }
        server.add_generic_rpc_handlers(
            (grpc.method_handlers_generic_handler(SERVICE_NAME, handlers),))
        server.add_registered_method_handlers(SERVICE_NAME, handlers)


class GrpcServer:
    """A started gRPC server and its health status, which follows ``ready`` every
    :data:`HEALTH_CHECK_S` (``SERVING`` while it holds, else ``NOT_SERVING``) and turns
    ``NOT_SERVING`` when :meth:`stop` begins, so that health watchers hear of it."""

    def __init__(self, server: grpc.aio.Server, health_servicer: health.aio.HealthServicer,
                 ready: Callable[[], Awaitable[bool]] | None, check_s: float) -> None:
        self.server = server
        self._health = health_servicer
        self._ready = ready
        self._check_s = check_s
        self._watch: asyncio.Task[None] | None = None

    async def _set(self, serving: bool) -> None:
        status = (health_pb2.HealthCheckResponse.SERVING if serving
                  else health_pb2.HealthCheckResponse.NOT_SERVING)
        for service in ("", SERVICE_NAME):
            await self._health.set(service, status)

    async def start(self) -> None:
        if self._ready is None:
            await self._set(True)
            await self.server.start()
            return
        # not SERVING (nor unknown) before readiness is known: the port opens first
        await self._set(False)
        await self.server.start()
        serving = await self._check(self._ready)
        await self._set(serving)
        self._watch = asyncio.create_task(self._follow(self._ready, serving))

    async def _check(self, ready: Callable[[], Awaitable[bool]]) -> bool:
        """``ready()``, False when it fails or hangs past the check interval."""
        try:
            return await asyncio.wait_for(ready(), timeout=max(self._check_s, 1.0))
        except Exception:  # a probe reports, never raises (a timeout included)
            logger.exception("gRPC health: the readiness check failed")
            return False

    async def _follow(self, ready: Callable[[], Awaitable[bool]], serving: bool) -> None:
        while True:
            await asyncio.sleep(self._check_s)
            now = await self._check(ready)
            if now != serving:
                serving = now
                logger.info("gRPC health: %s", "SERVING" if now else "NOT_SERVING")
                await self._set(now)

    async def stop(self, grace: float | None) -> None:
        """Say ``NOT_SERVING``, then stop the server, giving calls ``grace`` s."""
        if self._watch is not None:
            self._watch.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watch
        await self._health.enter_graceful_shutdown()
        await self.server.stop(grace)


def _address(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


async def start_grpc_server(pipeline: GroundingPipeline, port: int, host: str = "127.0.0.1", *,
                            max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                            metrics: GatewayMetrics | None = None,
                            inflight: InflightLimit | None = None,
                            ready: Callable[[], Awaitable[bool]] | None = None,
                            max_queue_s: float = MAX_QUEUE_S,
                            health_check_s: float = HEALTH_CHECK_S) -> GrpcServer:
    """Start the gRPC server (Grounding, health, reflection) on ``host:port``.

    Must be awaited inside the event loop that will serve it. Stop it with
    ``await server.stop(grace_s)``.

    Args:
        pipeline: what grounds the windows.
        port: TCP port; it must be free (``SO_REUSEPORT`` is off, so a taken
            port fails here instead of silently sharing).
        host: interface to listen on; ``"127.0.0.1"`` keeps it to this machine,
            ``"0.0.0.0"`` opens it to the LAN (no TLS: keep it behind the LAN).
        max_message_bytes: largest request, bytes (refused per message up to twice
            it, gRPC ending the call above); responses are not limited here (a
            client's own receive limit applies).
        metrics: the gateway's metrics, counting gRPC windows with the REST ones.
        inflight: the gateway's in-flight window limit, shared with REST; None: none.
        ready: the gateway's readiness, which the health status follows; None:
            ``SERVING`` until stopped.
        max_queue_s: :data:`MAX_QUEUE_S`.
        health_check_s: :data:`HEALTH_CHECK_S`.

    Raises:
        OSError: the address cannot be bound.
    """
    options: list[tuple[str, Any]] = [
        ("grpc.so_reuseport", 0),
        ("grpc.max_receive_message_length", 2 * max_message_bytes),
        # results are ours and as large as their windows (60,000 one-box tracks: 9.6 MB)
        ("grpc.max_send_message_length", -1),
        ("grpc.server_max_unrequested_time_in_server", max(1, round(max_queue_s))),
    ]
    server = grpc.aio.server(options=options)
    GroundingService(pipeline, metrics, inflight, max_message_bytes).add_to(server)
    health_servicer = health.aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    reflection.enable_server_reflection(
        (SERVICE_NAME, health.SERVICE_NAME, reflection.SERVICE_NAME), server)
    address = _address(host, port)
    try:
        server.add_insecure_port(address)
    except RuntimeError as exc:
        raise OSError(f"cannot listen for gRPC on {address}: {exc}") from exc
    out = GrpcServer(server, health_servicer, ready, health_check_s)
    await out.start()
    logger.info("gRPC %s listening on %s", SERVICE_NAME, address)
    return out
