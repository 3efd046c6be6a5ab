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

Anything that is not a :class:`pgg.errors.PggError` is logged with its
traceback and reported as ``INTERNAL`` without its text.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from typing import Any, NoReturn, Protocol

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from pgg.errors import InvalidInput, Overloaded, PggError
from pgg.pipeline import FinalizeResult, Submitted
from pgg.schemas import Window
from pgg.state import RecordingKey
from services.gateway import grpc_convert
from services.gateway.inflight import InflightLimit
from services.gateway.metrics import GatewayMetrics
from services.gateway.pb import grounding_pb2, grounding_pb2_grpc, result_pb2

logger = logging.getLogger(__name__)

SERVICE_NAME: str = grounding_pb2.DESCRIPTOR.services_by_name["Grounding"].full_name
"""``"pgg.v1.Grounding"``: the name health checks and reflection know the service by."""

DUPLICATE_KEY = "pgg-duplicate"
"""Initial metadata of ``GroundWindow``: ``"true"`` when the result is the one stored for
a repeated ``window_id`` (nothing applied again), else ``"false"``."""

DEFAULT_MAX_MESSAGE_BYTES = 8 * 1024 * 1024
"""Largest message accepted (RESOURCE_EXHAUSTED above it); the REST default body limit."""

_INTERNAL_DETAILS = "internal error while grounding; the gateway log has the traceback"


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
    await context.abort(grpc_convert.status_code(error), error.message,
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
                 inflight: InflightLimit | None = None) -> None:
        self._pipeline = pipeline
        self._metrics = metrics
        self._inflight = inflight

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
            self, request: grounding_pb2.GroundWindowRequest,
            context: grpc.aio.ServicerContext) -> result_pb2.GroundedResult:
        """Unary: one window in, its grounded result out; initial metadata
        ``pgg-duplicate`` says ``true`` for the result stored for a repeated
        ``window_id`` (REST's ``X-PGG-Duplicate``)."""
        outcome = await self._ground(request)
        if isinstance(outcome, PggError):
            await _abort(context, outcome)
        result, duplicate = outcome
        await context.send_initial_metadata(((DUPLICATE_KEY, str(duplicate).lower()),))
        return result

    async def StreamWindows(  # noqa: N802
            self, requests: AsyncIterator[grounding_pb2.GroundWindowRequest],
            context: grpc.aio.ServicerContext) -> AsyncIterator[grounding_pb2.StreamResponse]:
        """Bidirectional: one response per window, in order; errors do not end the stream."""
        async for request in requests:
            # a stream waits for a slot: refusing this window while the next one is
            # applied would make its retry late
            outcome = await self._ground(request, wait=True)
            window_id = request.window.window_id
            if isinstance(outcome, PggError):
                yield grounding_pb2.StreamResponse(window_id=window_id,
                                                   error=grpc_convert.error_to_proto(outcome))
            else:
                result, duplicate = outcome
                yield grounding_pb2.StreamResponse(window_id=window_id, result=result,
                                                   duplicate=duplicate)

    async def Finalize(  # noqa: N802
            self, request: grounding_pb2.FinalizeRequest,
            context: grpc.aio.ServicerContext) -> grounding_pb2.FinalizeResponse:
        """The recording's RTS-smoothed speeds and final OSM matches."""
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


def _address(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


async def start_grpc_server(pipeline: GroundingPipeline, port: int, host: str = "127.0.0.1", *,
                            max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                            metrics: GatewayMetrics | None = None,
                            inflight: InflightLimit | None = None) -> grpc.aio.Server:
    """Start the gRPC server (Grounding, health, reflection) on ``host:port``.

    Must be awaited inside the event loop that will serve it. Stop it with
    ``await server.stop(grace_s)``.

    Args:
        pipeline: what grounds the windows.
        port: TCP port; it must be free (``SO_REUSEPORT`` is off, so a taken
            port fails here instead of silently sharing).
        host: interface to listen on; ``"127.0.0.1"`` keeps it to this machine,
            ``"0.0.0.0"`` opens it to the LAN (no TLS: keep it behind the LAN).
        max_message_bytes: largest request and response, bytes.
        metrics: the gateway's metrics, counting gRPC windows with the REST ones.
        inflight: the gateway's in-flight window limit, shared with REST; None: none.

    Raises:
        OSError: the address cannot be bound.
    """
    options: list[tuple[str, Any]] = [
        ("grpc.so_reuseport", 0),
        ("grpc.max_receive_message_length", max_message_bytes),
        ("grpc.max_send_message_length", max_message_bytes),
    ]
    server = grpc.aio.server(options=options)
    grounding_pb2_grpc.add_GroundingServicer_to_server(  # type: ignore[no-untyped-call]
        GroundingService(pipeline, metrics, inflight), server)
    health_servicer = health.aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    reflection.enable_server_reflection(
        (SERVICE_NAME, health.SERVICE_NAME, reflection.SERVICE_NAME), server)
    address = _address(host, port)
    try:
        server.add_insecure_port(address)
    except RuntimeError as exc:
        raise OSError(f"cannot listen for gRPC on {address}: {exc}") from exc
    await server.start()
    for service in ("", SERVICE_NAME):
        await health_servicer.set(service, health_pb2.HealthCheckResponse.SERVING)
    logger.info("gRPC %s listening on %s", SERVICE_NAME, address)
    return server
