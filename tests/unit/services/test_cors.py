"""CORS for browser clients (``PGG_CORS_ORIGINS``): off by default, the allowed origins
only, problem responses included, and a clear start-up error for a malformed origin."""

from __future__ import annotations

import json
from collections.abc import Callable

import pytest
from fastapi import FastAPI
from pydantic import ValidationError
from svc_helpers import AppClient

from pgg.schemas import Window
from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings

Make = Callable[[FastAPI], AppClient]
PAGE = "http://ops.lan:3000"
PREFLIGHT = {"Origin": PAGE, "Access-Control-Request-Method": "POST",
             "Access-Control-Request-Headers": "content-type,content-encoding"}


def _app(make: Make, origins: str) -> AppClient:
    return make(create_app(GatewaySettings(cors_origins=origins)))


def _window(window: Window, recording: str) -> bytes:
    data = json.loads(window.model_dump_json())
    data.update(recording_id=recording, window_id=f"{recording}/0")
    return json.dumps(data).encode()


def test_off_by_default(make_client: Make, walk: list[Window]) -> None:
    api = _app(make_client, "")
    resp = api.post("/v1/windows", content=_window(walk[0], "a"),
                    headers={"Origin": PAGE, "content-type": "application/json"})
    assert resp.status_code == 200
    assert not [h for h in resp.headers if h.startswith("access-control-")]
    assert api.request("OPTIONS", "/v1/windows", headers=PREFLIGHT).status_code == 405


def test_an_allowed_origin(make_client: Make, walk: list[Window]) -> None:
    api = _app(make_client, f"http://other:1,{PAGE}")
    pre = api.request("OPTIONS", "/v1/windows", headers=PREFLIGHT)
    assert pre.status_code == 200
    assert pre.headers["access-control-allow-origin"] == PAGE
    assert "POST" in pre.headers["access-control-allow-methods"]
    assert {"content-type", "content-encoding"} <= set(
        pre.headers["access-control-allow-headers"].lower().replace(" ", "").split(","))
    resp = api.post("/v1/windows", content=_window(walk[0], "b"),
                    headers={"Origin": PAGE, "content-type": "application/json"})
    assert resp.status_code == 200 and resp.headers["access-control-allow-origin"] == PAGE
    assert resp.headers["access-control-expose-headers"] == "X-PGG-Duplicate, Retry-After"
    bad = api.post("/v1/windows", content=b"{}",
                   headers={"Origin": PAGE, "content-type": "application/json"})
    assert bad.status_code == 422 and bad.headers["access-control-allow-origin"] == PAGE
    other = api.post("/v1/windows", content=_window(walk[0], "c"),
                     headers={"Origin": "http://evil.example", "content-type": "application/json"})
    assert "access-control-allow-origin" not in other.headers
    refused = api.request("OPTIONS", "/v1/windows",
                          headers=PREFLIGHT | {"Origin": "http://evil.example"})
    assert refused.status_code == 400


def test_any_origin(make_client: Make) -> None:
    api = _app(make_client, "*")
    resp = api.get("/healthz", headers={"Origin": "http://anything:9"})
    assert resp.headers["access-control-allow-origin"] == "*"


def test_origins_are_read_as_browsers_send_them(make_client: Make) -> None:
    settings = GatewaySettings(cors_origins="HTTP://Ops.LAN:3000, https://x.example:443, "
                                            "http://y.example:80, http://[::1]:8080")
    assert settings.cors_origin_list() == [PAGE, "https://x.example", "http://y.example",
                                           "http://[::1]:8080"]
    api = make_client(create_app(settings))
    pre = api.request("OPTIONS", "/v1/windows", headers=PREFLIGHT)
    assert pre.status_code == 200 and pre.headers["access-control-allow-origin"] == PAGE


def test_a_crash_is_a_500_problem_with_the_cors_headers(make_client: Make,
                                                         monkeypatch: pytest.MonkeyPatch,
                                                         walk: list[Window]) -> None:
    app = create_app(GatewaySettings(cors_origins=PAGE))
    api = make_client(app)

    async def crash(*_: object) -> None:
        raise RuntimeError("secret internals")

    monkeypatch.setattr(app.state.pipeline, "submit", crash)
    resp = api.post("/v1/windows", content=_window(walk[0], "crash"),
                    headers={"Origin": PAGE, "content-type": "application/json"})
    assert resp.status_code == 500
    assert resp.headers["content-type"].startswith("application/problem+json")
    assert resp.headers["access-control-allow-origin"] == PAGE
    assert "secret" not in resp.text and resp.json()["title"] == "internal error"
    count = app.state.metrics.registry.get_sample_value(
        "pgg_http_request_duration_seconds_count",
        {"service": "gateway", "method": "POST", "route": "/v1/windows", "status": "500"})
    assert count == 1


def test_origins_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PGG_CORS_ORIGINS", f" {PAGE} , http://[::1]:8080 ,")
    assert GatewaySettings().cors_origin_list() == [PAGE, "http://[::1]:8080"]
    monkeypatch.setenv("PGG_CORS_ORIGINS", f"{PAGE},*")
    assert GatewaySettings().cors_origin_list() == ["*"]


@pytest.mark.parametrize("origins", ["ops.lan:3000", "http://ops.lan:3000/", "ftp://ops.lan",
                                     "http://ops.lan/app", "http://a b", "http://*.lan"])
def test_a_malformed_origin_fails_at_start(origins: str) -> None:
    with pytest.raises(ValidationError) as exc:
        GatewaySettings(cors_origins=origins)
    assert exc.value.errors()[0]["loc"] == ("cors_origins",)
    assert "is not a browser origin" in str(exc.value)
