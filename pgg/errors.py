"""The one exception hierarchy of pgg and the table that maps it to transports.

Every error raised on purpose by pgg derives from :class:`PggError`. Lower-layer
errors (pyproj, shapely, osmium, redis, httpx) are translated at the boundary
with ``raise X(...) from exc`` so callers never need to know about them.

``ERROR_TABLE`` maps each class to an HTTP status and a gRPC status-code name;
the REST and gRPC adapters both read it (the core never imports grpc, so the
code is stored by name, e.g. ``"INVALID_ARGUMENT"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


def _rebuilt(cls: type[BaseException], args: tuple[Any, ...],
             state: dict[str, Any]) -> BaseException:
    """An exception of ``cls`` with ``args`` and the attributes ``state``, ``__init__``
    not called (the unpickling half of :class:`PickledByState`)."""
    error = cls.__new__(cls, *args)
    error.__dict__.update(state)
    return error


class PickledByState(BaseException):
    """An exception pickled as its ``args`` and attributes, rebuilt without ``__init__``.

    :class:`BaseException` pickles by calling the class again with ``args``; an
    ``__init__`` that takes other arguments than the ``args`` it hands up
    (``InvalidInput(field, reason)`` has ``args == ("field: reason",)``) then fails
    with ``TypeError``, and a process pool whose worker raised it breaks
    (``BrokenProcessPool``, the error lost). Mix it in first:
    ``class E(PickledByState, ValueError)``.
    """

    def __reduce__(self) -> tuple[Any, ...]:
        return _rebuilt, (type(self), self.args, dict(vars(self)))


class PggError(PickledByState, Exception):
    """Base of every error pgg raises on purpose (picklable with its attributes, so it
    crosses a process pool: :class:`PickledByState`)."""

    title = "pgg error"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class InvalidInput(PggError):
    """The caller sent something pgg cannot use.

    Args:
        field: dotted path of the offending field, e.g. ``frames[3].pose.lat_deg``.
        reason: what is wrong with it, in words an operator can act on.
        limit: the setting whose limit the field exceeds (``PGG_MAX_FRAMES``), if any;
            problem+json's ``limit`` member, gRPC's ``pgg-error-limit``.
    """

    title = "invalid input"

    def __init__(self, field: str, reason: str, *, limit: str | None = None) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason
        self.limit = limit


class NotFound(PggError):
    """A named resource (recording, track, map, model file) does not exist."""

    title = "not found"


class Conflict(PggError):
    """The request conflicts with stored state (stale version, out-of-order window)."""

    title = "conflict"


class UpstreamUnavailable(PggError):
    """A dependency (state store, stage service, LLM) could not be reached."""

    title = "upstream unavailable"


class Overloaded(UpstreamUnavailable):
    """The service holds as many requests as it may (load shedding): retry after
    ``retry_after_s`` seconds. Reported as 503 with ``Retry-After`` / gRPC
    ``UNAVAILABLE``, both of which clients retry."""

    title = "overloaded"

    def __init__(self, message: str, retry_after_s: int = 1) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


@dataclass(frozen=True)
class ErrorMapping:
    """How one error class is reported on each transport."""

    http_status: int
    grpc_code: str


ERROR_TABLE: dict[type[PggError], ErrorMapping] = {
    InvalidInput: ErrorMapping(422, "INVALID_ARGUMENT"),
    NotFound: ErrorMapping(404, "NOT_FOUND"),
    Conflict: ErrorMapping(409, "ABORTED"),
    UpstreamUnavailable: ErrorMapping(503, "UNAVAILABLE"),
    PggError: ErrorMapping(500, "INTERNAL"),
}


def mapping_for(error: PggError) -> ErrorMapping:
    """Return the transport mapping of ``error``, using its nearest listed base class."""
    for cls in type(error).__mro__:
        if cls in ERROR_TABLE:
            return ERROR_TABLE[cls]  # type: ignore[index]
    return ERROR_TABLE[PggError]
