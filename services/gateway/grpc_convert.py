"""Conversion between the gRPC messages (proto/pgg/v1) and the pydantic models.

The proto messages carry the same fields, under the same names, as the models
in :mod:`pgg.schemas`, so a window is converted generically (proto -> plain
data -> :func:`pgg.schemas.parse_window`) and every bound is checked by the
one pydantic model, with the same field-naming error as over REST. Fields the
sender left unset (proto3 ``optional`` without a value, empty repeated fields)
are left out of the data so the model's defaults apply.

Errors: :func:`status_code` maps a :class:`pgg.errors.PggError` to a
``grpc.StatusCode`` through :data:`pgg.errors.ERROR_TABLE`.
"""

from __future__ import annotations

from typing import Any, TypeVar

import grpc
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message
from pydantic import BaseModel, ValidationError

from pgg.errors import InvalidInput, PggError, mapping_for
from pgg.pipeline import FinalizeResult
from pgg.schemas import (
    Fact,
    GroundedResult,
    Window,
    error_loc,
    error_reason,
    field_path,
    parse_window,
)
from services.gateway.pb import grounding_pb2, result_pb2, window_pb2

_M = TypeVar("_M", bound=BaseModel)

_KIND_TO_PROTO: dict[str, int] = {
    "building": result_pb2.FACT_KIND_BUILDING,
    "path": result_pb2.FACT_KIND_PATH,
    "person": result_pb2.FACT_KIND_PERSON,
    "car": result_pb2.FACT_KIND_CAR,
    "count": result_pb2.FACT_KIND_COUNT,
}
_KIND_FROM_PROTO: dict[int, str] = {v: k for k, v in _KIND_TO_PROTO.items()}
_OMIT: Any = object()


def _validate(model: type[_M], data: dict[str, Any], prefix: str) -> _M:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        reason, limit = error_reason(first)
        raise InvalidInput(field_path(error_loc(first), prefix), reason, limit=limit) from exc


def message_data(message: Message, *, unset: Any = _OMIT) -> dict[str, Any]:
    """A proto message as plain data.

    Singular fields without presence (plain proto3 scalars) are always
    included; ``optional`` scalars and message fields only when set, else
    left out (or set to ``unset``, e.g. ``None`` for the models whose
    nullable fields have no default); repeated fields only when non-empty;
    maps as dicts. Enums stay numbers.
    """
    data: dict[str, Any] = {}
    for field in message.DESCRIPTOR.fields:
        value = getattr(message, field.name)
        is_message = field.type == FieldDescriptor.TYPE_MESSAGE
        if is_message and field.message_type.GetOptions().map_entry:
            if len(value):
                data[field.name] = dict(value)
        elif field.is_repeated:
            if len(value):
                data[field.name] = [message_data(v, unset=unset) if is_message else v
                                    for v in value]
        elif not field.has_presence or message.HasField(field.name):
            data[field.name] = message_data(value, unset=unset) if is_message else value
        elif unset is not _OMIT:
            data[field.name] = unset
    return data


def window_from_proto(message: window_pb2.Window) -> Window:
    """Validate a proto window as a :class:`pgg.schemas.Window`.

    Raises:
        InvalidInput: naming the first offending field, e.g. ``frames[2].pose.lat_deg``.
    """
    return parse_window(message_data(message))


def window_to_proto(window: Window) -> window_pb2.Window:
    """The proto form of a window (what a gRPC client sends)."""
    return window_pb2.Window(**window.model_dump(exclude_none=True))


def fact_to_proto(fact: Fact) -> result_pb2.Fact:
    """The proto form of one fact."""
    data = fact.model_dump(exclude_none=True)
    data["kind"] = _KIND_TO_PROTO[fact.kind]
    return result_pb2.Fact(**data)


def fact_from_proto(message: result_pb2.Fact, field: str = "fact") -> Fact:
    """A proto fact as a :class:`pgg.schemas.Fact`.

    Raises:
        InvalidInput: for an unknown kind or a value out of its bounds.
    """
    data = message_data(message, unset=None)
    kind = _KIND_FROM_PROTO.get(message.kind)
    if kind is None:
        raise InvalidInput(f"{field}.kind", f"unknown fact kind {message.kind}; valid: "
                           + ", ".join(result_pb2.FactKind.Name(v) for v in _KIND_FROM_PROTO))
    data["kind"] = kind
    return _validate(Fact, data, field)


def result_to_proto(result: GroundedResult) -> result_pb2.GroundedResult:
    """The proto form of a grounded result."""
    return result_pb2.GroundedResult(
        window_id=result.window_id, description=result.description,
        facts=[fact_to_proto(f) for f in result.facts], counts=result.counts,
        skipped=result.skipped, timings_ms=result.timings_ms,
        augmentation=result_pb2.AugmentationReport(**result.augmentation.model_dump(
            exclude_none=True)))


def result_from_proto(message: result_pb2.GroundedResult) -> GroundedResult:
    """A proto grounded result as a :class:`pgg.schemas.GroundedResult`.

    Raises:
        InvalidInput: naming the offending field, e.g. ``facts[1].kind``.
    """
    data = message_data(message, unset=None)
    data["facts"] = [fact_from_proto(f, f"facts[{i}]") for i, f in enumerate(message.facts)]
    return _validate(GroundedResult, data, "result")


def finalize_to_proto(result: FinalizeResult) -> grounding_pb2.FinalizeResponse:
    """The proto answer of ``Finalize``."""
    return grounding_pb2.FinalizeResponse(
        robot_id=result.robot_id, recording_id=result.recording_id,
        windows_applied=result.windows_applied,
        speeds=[fact_to_proto(f) for f in result.speeds],
        matches=[fact_to_proto(f) for f in result.matches])


def finalize_from_proto(message: grounding_pb2.FinalizeResponse) -> FinalizeResult:
    """A proto ``Finalize`` answer as a :class:`pgg.pipeline.FinalizeResult`."""
    return FinalizeResult(
        robot_id=message.robot_id, recording_id=message.recording_id,
        windows_applied=message.windows_applied,
        speeds=[fact_from_proto(f, f"speeds[{i}]") for i, f in enumerate(message.speeds)],
        matches=[fact_from_proto(f, f"matches[{i}]") for i, f in enumerate(message.matches)])


def status_code(error: PggError) -> grpc.StatusCode:
    """The gRPC status of ``error``, from :data:`pgg.errors.ERROR_TABLE` (by code name)."""
    return grpc.StatusCode[mapping_for(error).grpc_code]


def error_to_proto(error: PggError) -> grounding_pb2.Error:
    """A per-window error on a stream: the same code, title and message as a unary call."""
    message = grounding_pb2.Error(code=status_code(error).name, title=error.title,
                                  message=error.message)
    if isinstance(error, InvalidInput):
        message.field = error.field
        if error.limit is not None:
            message.limit = error.limit
    return message
