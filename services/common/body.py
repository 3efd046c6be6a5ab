"""JSON request bodies validated straight from bytes (``model_validate_json``).

FastAPI's own body handling runs ``json.loads`` and then validates the Python
objects: for a window of 60 frames and 300 detections that is about 3.5 ms per
request, against about 0.5 ms for pydantic's JSON-mode validation of the same bytes
in one pass. The stage routes that take windows declare their body with
:func:`json_body` instead; errors come out as the same ``RequestValidationError``
(``loc`` starting with ``"body"``), so problem+json names the field as before, and
:func:`json_body_openapi` puts the same ``requestBody`` into the OpenAPI document.
"""

from __future__ import annotations

import email.message
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from fastapi import Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError
from pydantic.json_schema import GenerateJsonSchema, JsonSchemaValue, models_json_schema
from pydantic_core import core_schema

M = TypeVar("M", bound=BaseModel)

UTF8_BOM = b"\xef\xbb\xbf"
"""A byte order mark some clients (.NET, Windows tools) put before their JSON."""
#: Body models by schema name, for :func:`add_body_schemas`.
_BODY_MODELS: dict[str, type[BaseModel]] = {}
_REF = "#/components/schemas/{model}"


def _is_json(content_type: str | None) -> bool:
    """Whether a ``content-type`` header is JSON (``application/json`` or ``*+json``)."""
    if not content_type:
        return False
    message = email.message.Message()
    message["content-type"] = content_type
    subtype = message.get_content_subtype()
    return message.get_content_maintype() == "application" and (
        subtype == "json" or subtype.endswith("+json"))


def body_errors(exc: ValidationError) -> list[dict[str, Any]]:
    """pydantic errors of a body, ``loc`` prefixed with ``"body"`` as FastAPI reports them.

    Invalid JSON (pydantic's ``json_invalid``, which has no location) keeps its
    parser message in ``ctx.error`` (``"EOF while parsing a value at line 1 column 9"``).
    """
    out: list[dict[str, Any]] = []
    for err in exc.errors(include_url=False):
        item = dict(err)
        item["loc"] = ("body", *err["loc"])
        item.pop("input", None)  # a whole window is not echoed into the problem
        out.append(item)
    return out


def json_body(model: type[M]) -> Callable[[Request], Awaitable[M]]:
    """A dependency that reads the request body and validates it as ``model`` (JSON mode).

    A missing body or a non-JSON ``content-type`` is a validation error at ``body``,
    as with FastAPI's own body parameters; a leading UTF-8 byte order mark is
    skipped. Validation is strict, as the OpenAPI document says: ``true`` or
    ``"1.5"`` is no number (pydantic's lax mode took them as 1.0 and 1.5); an
    integral number may still be written ``2448.0`` (:data:`pgg.schemas.WireInt`).
    Use with :func:`json_body_openapi`.
    """
    async def parse(request: Request) -> M:
        data = await request.body()
        if not data:
            raise RequestValidationError([{"type": "missing", "loc": ("body",),
                                           "msg": "Field required"}])
        if not _is_json(request.headers.get("content-type")):
            raise RequestValidationError([{
                "type": "content_type", "loc": ("body",),
                "msg": "content-type must be application/json, got "
                       f"{request.headers.get('content-type') or 'none'!r}"}])
        if data.startswith(UTF8_BOM):  # RFC 8259 8.1: a parser MAY ignore one
            data = data[len(UTF8_BOM):]
        try:
            return model.model_validate_json(data, strict=True)
        except ValidationError as exc:
            raise RequestValidationError(body_errors(exc)) from exc

    parse.__name__ = f"json_body_{model.__name__}"
    return parse


def json_response(model: BaseModel) -> Response:
    """``model`` as a JSON response, serialized once: returned as a model, FastAPI would
    validate it against the route's ``response_model`` again first (and re-validating a
    window re-normalizes its quaternions)."""
    return Response(model.model_dump_json(), media_type="application/json")


def json_body_openapi(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` for a route whose body is :func:`json_body` of ``model``."""
    _BODY_MODELS[model.__name__] = model
    return {"requestBody": {"content": {"application/json": {
        "schema": {"$ref": _REF.format(model=model.__name__)}}}, "required": True}}


class _BodySchema(GenerateJsonSchema):
    """JSON Schema of a body as it is sent: binary fields are base64 text."""

    def bytes_schema(self, schema: core_schema.BytesSchema) -> JsonSchemaValue:
        out = super().bytes_schema(schema)
        out.pop("format", None)
        out["contentEncoding"] = "base64"
        for key in ("minLength", "maxLength"):  # bytes -> the base64 text that holds them
            if key in out:
                out[key] = 4 * -(-int(out[key]) // 3)
        return out


def add_body_schemas(schema: dict[str, Any]) -> None:
    """Add to an OpenAPI ``schema`` the component schemas of its :func:`json_body_openapi`
    request bodies (those it refers to but does not define yet), with their ``$defs``.
    """
    comps = schema.setdefault("components", {}).setdefault("schemas", {})
    wanted: list[type[BaseModel]] = []
    for item in schema.get("paths", {}).values():
        for op in item.values():
            ref = (op.get("requestBody", {}).get("content", {}).get("application/json", {})
                   .get("schema", {}).get("$ref", "")) if isinstance(op, dict) else ""
            name = ref.rsplit("/", 1)[-1]
            if name in _BODY_MODELS and name not in comps:
                wanted.append(_BODY_MODELS[name])
    if not wanted:
        return
    _, top = models_json_schema([(m, "validation") for m in wanted], ref_template=_REF,
                                schema_generator=_BodySchema)
    for name, definition in top.get("$defs", {}).items():
        comps.setdefault(name, definition)
    schema["components"]["schemas"] = dict(sorted(comps.items()))
