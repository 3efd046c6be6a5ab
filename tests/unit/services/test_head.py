"""HEAD wherever GET is (RFC 9110 9.3.2), in the gateway and every stage service: the
GET's status and headers, Content-Length included, and no body."""

from __future__ import annotations

import json
from collections.abc import Callable
from urllib.parse import quote

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute
from svc_helpers import AppClient

from pgg.schemas import Window
from services.augmentation.app import create_app as augmentation_app
from services.gateway.app import create_app as gateway_app
from services.gateway.settings import GatewaySettings
from services.grounding.app import create_app as grounding_app
from services.perception.app import create_app as perception_app

Make = Callable[[FastAPI], AppClient]
APPS: dict[str, Callable[[], FastAPI]] = {
    "gateway": lambda: gateway_app(GatewaySettings()), "grounding": grounding_app,
    "perception": perception_app, "augmentation": augmentation_app}
CHANGING = {"/metrics"}  # a GET counts itself: its length changes from call to call


def _get_paths(app: FastAPI) -> list[str]:
    """Every GET route without path parameters (those of the OpenAPI document and the
    docs pages alike)."""
    return sorted({r.path for r in app.routes if isinstance(getattr(r, "methods", None), set)
                   and "GET" in r.methods and "{" not in r.path})


@pytest.mark.parametrize("service", sorted(APPS))
def test_head_answers_every_get_route_like_get_without_a_body(make_client: Make,
                                                             service: str) -> None:
    api = make_client(APPS[service]())
    paths = _get_paths(api.app)
    assert {"/healthz", "/metrics", "/openapi.json"} <= set(paths)
    for path in paths:
        got = api.get(path)
        head = api.request("HEAD", path)
        assert head.status_code == got.status_code, path
        assert head.content == b"", path
        assert head.headers["content-type"] == got.headers["content-type"], path
        if path not in CHANGING:
            assert head.headers["content-length"] == str(len(got.content)), path
            assert dict(head.headers) == dict(got.headers), path
        else:
            assert int(head.headers["content-length"]) > 0


def test_head_on_a_recordings_tracks_and_a_missing_one(make_client: Make,
                                                      walk: list[Window]) -> None:
    api = make_client(gateway_app(GatewaySettings()))
    body = json.loads(walk[0].model_dump_json())
    assert api.post("/v1/windows", json=body).status_code == 200
    path = (f"/v1/recordings/{quote(walk[0].robot_id, safe='')}/"
            f"{quote(walk[0].recording_id, safe='')}/tracks")
    got, head = api.get(path), api.request("HEAD", path)
    assert (head.status_code, head.content) == (200, b"")
    assert head.headers["content-length"] == str(len(got.content))
    missing = api.request("HEAD", "/v1/recordings/r/none/tracks")
    assert missing.status_code == 404 and missing.content == b""
    assert missing.headers["content-type"].startswith("application/problem+json")


def test_head_where_no_get_is_405_and_allow_names_head_with_get(make_client: Make) -> None:
    api = make_client(gateway_app(GatewaySettings()))
    refused = api.request("HEAD", "/v1/windows")
    assert (refused.status_code, refused.content) == (405, b"")
    assert refused.headers["allow"] == "POST"
    wrong = api.post("/healthz")
    assert wrong.status_code == 405 and wrong.headers["allow"] == "GET, HEAD"
    assert wrong.headers["content-type"].startswith("application/problem+json")
    assert api.request("DELETE", "/v1/maps").headers["allow"] == "GET, HEAD, PUT"
    assert api.request("HEAD", "/v1/nope").status_code == 404


def test_head_is_timed_as_head_under_its_route(make_client: Make) -> None:
    api = make_client(gateway_app(GatewaySettings()))
    assert api.request("HEAD", "/healthz").status_code == 200
    assert ('pgg_http_request_duration_seconds_count{method="HEAD",route="/healthz",'
            'service="gateway",status="200"} 1.0') in api.get("/metrics").text


def test_the_openapi_document_lists_no_head_operations(make_client: Make) -> None:
    """HEAD is served, not declared: the document keeps one operation per GET route."""
    api = make_client(gateway_app(GatewaySettings()))
    doc = api.get("/openapi.json").json()
    assert not [p for p, item in doc["paths"].items() if "head" in item]
    assert all("HEAD" not in r.methods for r in api.app.routes if isinstance(r, APIRoute))
