"""RFC 9457 problem+json for every error a pgg service returns.

The status comes from :data:`pgg.errors.ERROR_TABLE`; ``field`` names the
offending input field as a dotted path (``frames[2].pose.lat_deg``), converted
from pydantic's ``loc``.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Sequence
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from pgg.errors import Overloaded, PggError, mapping_for
from pgg.schemas import error_loc, error_reason
from pgg.schemas import field_path as schema_field_path
from services.common.body import add_body_schemas

PROBLEM_MEDIA_TYPE = "application/problem+json"
TYPE_BASE = "urn:pgg:problem:"
_LOG = logging.getLogger("pgg.services")


class Problem(BaseModel):
    """An RFC 9457 problem detail."""

    type: str
    title: str
    status: int
    detail: str
    instance: str
    field: str | None = None
    limit: str | None = None


class BodyTooLarge(HTTPException):
    """The request body exceeds the configured limit (413).

    An HTTPException so that FastAPI re-raises it from body parsing instead of
    turning it into a 400.
    """

    def __init__(self, limit_name: str, limit_bytes: int, *, decoded: bool = False) -> None:
        what = "decoded request body" if decoded else "request body"
        super().__init__(413, f"{what} exceeds {limit_name}={limit_bytes} bytes")
        self.limit_name = limit_name
        self.limit_bytes = limit_bytes


class UnsupportedEncoding(HTTPException):
    """The body's ``Content-Encoding`` is not one pgg decodes (415, RFC 9110 15.5.16:
    ``Accept-Encoding`` names those it does)."""

    def __init__(self, coding: str, accepted: str) -> None:
        super().__init__(415, f"content-encoding {coding!r} is not supported; send the body "
                              f"uncoded or as one of: {accepted}",
                         headers={"Accept-Encoding": accepted})


def slug(title: str) -> str:
    """``"invalid input"`` -> ``"invalid-input"`` (the tail of the problem ``type``)."""
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")


def field_path(loc: Sequence[int | str]) -> str:
    """pydantic ``loc`` -> dotted field path; the ``body``/``query``/``path`` head is dropped.

    ``("body", "frames", 2, "pose", "lat_deg")`` -> ``"frames[2].pose.lat_deg"``.
    """
    parts = tuple(loc)
    if parts and parts[0] in ("body", "query", "path", "header", "cookie"):
        parts = parts[1:]
    return schema_field_path(parts)


def problem_response(request: Request, status: int, title: str, detail: str, *,
                     field: str | None = None, limit: str | None = None,
                     headers: dict[str, str] | None = None) -> JSONResponse:
    """A problem+json response for ``request``."""
    body: dict[str, Any] = {"type": TYPE_BASE + slug(title), "title": title, "status": status,
                            "detail": detail, "instance": request.url.path}
    if field is not None:
        body["field"] = field
    if limit is not None:
        body["limit"] = limit
    observe = getattr(request.app.state, "on_problem", None)
    if observe is not None:
        observe(slug(title))
    return JSONResponse(body, status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


async def pgg_error_response(request: Request, exc: Exception) -> JSONResponse:
    """The problem+json of a :class:`~pgg.errors.PggError` (its status, ``field``, and
    ``Retry-After`` for :class:`~pgg.errors.Overloaded`)."""
    assert isinstance(exc, PggError)
    mapping = mapping_for(exc)
    if mapping.http_status >= 500 and not isinstance(exc, Overloaded):  # shed load quietly
        _LOG.warning("%s %s: %s", request.method, request.url.path, exc)
    headers = ({"Retry-After": str(exc.retry_after_s)} if isinstance(exc, Overloaded)
               else None)
    return problem_response(request, mapping.http_status, exc.title, exc.message,
                            field=getattr(exc, "field", None),
                            limit=getattr(exc, "limit", None), headers=headers)


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = exc.errors()
    first = errors[0] if errors else {"loc": ("body",), "msg": "invalid request"}
    if first.get("type") == "json_invalid":
        loc = tuple(first.get("loc", ()))
        ctx: Any = first.get("ctx") or {}
        reason = ctx.get("error", "invalid JSON") if isinstance(ctx, dict) else "invalid JSON"
        where = f" at character {loc[-1]}" if len(loc) > 1 else ""  # pydantic: in reason
        return problem_response(request, 422, "invalid input",
                                f"body: not valid JSON{where} ({reason})", field="body")
    path = field_path(error_loc(first) or ("body",))
    reason, limit = error_reason(first)
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return problem_response(request, 422, "invalid input", f"{path}: {reason}{more}",
                            field=path, limit=limit)


async def _too_large(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, BodyTooLarge)
    return problem_response(request, 413, "payload too large", str(exc.detail), field="body",
                            limit=exc.limit_name)


_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


def _allowed_methods(request: Request) -> str | None:
    """Every method some route serves at the request's path (``Allow`` of a 405: the
    router names only the first route's, and ``GET`` and ``PUT /v1/maps`` are two);
    ``HEAD`` wherever ``GET`` is (:class:`services.common.head.HeadAsGet`)."""
    routes = request.app.router.routes
    allowed = {m for m in _METHODS if any(
        route.matches(dict(request.scope, method=m))[0] == Match.FULL for route in routes)}
    if "GET" in allowed:
        allowed.add("HEAD")
    return ", ".join(m for m in _METHODS if m in allowed) or None


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    title = {404: "not found", 405: "method not allowed",
             415: "unsupported media type"}.get(exc.status_code, "http error")
    headers = dict(exc.headers) if exc.headers else {}
    if exc.status_code == 405 and (allow := _allowed_methods(request)):
        headers["Allow"] = allow
    return problem_response(request, exc.status_code, title, str(exc.detail),
                            field="content-encoding" if isinstance(exc, UnsupportedEncoding)
                            else None, headers=headers or None)


async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    _LOG.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem_response(request, 500, "internal error",
                            f"unexpected {type(exc).__name__}; see the service log")


class UnexpectedErrors:
    """The 500 problem for an exception no handler took, answered here, inside the
    app's middleware, rather than by Starlette's outermost ``ServerErrorMiddleware``:
    a middleware added later (the gateway's CORS) then adds its headers to it too.
    An exception after the response has started is re-raised (nothing can be sent).

    A client that closed the connection before its body had arrived (a robot whose
    link dropped mid-upload: starlette's ``ClientDisconnect``) is no server error:
    one info line, no traceback, no response (there is no one to send it to), no
    ``internal-error`` count; the metrics time it under status 499.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracked(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, tracked)
        except ClientDisconnect:
            _LOG.info("%s %s: the client closed the connection before its request had "
                      "arrived (counted as status 499)", scope.get("method"),
                      scope.get("path"))
        except Exception as exc:
            if started:
                raise
            response = await _unexpected(Request(scope), exc)
            await response(scope, receive, send)


def install_problem_handlers(app: FastAPI, on_problem: Callable[[str], None] | None = None,
                             ) -> None:
    """Route every error of ``app`` to problem+json; ``on_problem(slug)`` counts them."""
    app.state.on_problem = on_problem
    app.add_exception_handler(PggError, pgg_error_response)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(BodyTooLarge, _too_large)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _unexpected)


def problem_responses(*statuses: int, shed: bool = False) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entries documenting problem+json for ``statuses``
    (``shed``: the route's 503 is also the gateway's load shedding)."""
    words = {400: "bad request", 404: "unknown resource", 409: "conflict",
             413: "body over PGG_MAX_BODY_BYTES (as sent, and decoded)",
             415: "a Content-Encoding other than gzip or deflate",
             422: "invalid input (field names the path)",
             503: "a dependency (state store, stage service) is unavailable"
                  + (", or the gateway holds PGG_MAX_INFLIGHT windows (overloaded; "
                     "Retry-After says when to retry)" if shed else "")}
    ref = {"$ref": "#/components/schemas/Problem"}
    return {s: {"description": words.get(s, "error"),
                "content": {PROBLEM_MEDIA_TYPE: {"schema": ref}}} for s in statuses}


def add_problem_schema(app: FastAPI) -> None:
    """Make ``app.openapi()`` include the :class:`Problem` schema the responses refer to
    (and the schemas of :func:`services.common.body.json_body` request bodies)."""
    base = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = base()
            comps = schema.setdefault("components", {}).setdefault("schemas", {})
            comps["Problem"] = Problem.model_json_schema(
                ref_template="#/components/schemas/{model}")
            add_body_schemas(schema)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
