"""A client that closes the connection mid-upload (a robot whose link dropped) is no
server error: no traceback, no response, no ``internal-error``, timed as status 499."""

from __future__ import annotations

import gzip
import logging
from collections.abc import Callable
from typing import Any

import pytest
from fastapi import FastAPI
from svc_helpers import AppClient

from pgg.schemas import Window
from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings
from services.perception.app import create_app as perception_app

Make = Callable[[FastAPI], AppClient]


def _cut_upload(api: AppClient, path: str, body: bytes, coding: str) -> list[dict[str, Any]]:
    """Send the first half of ``body`` to ``path``, then the client's disconnect; the
    ASGI messages the app sent back."""
    headers = [(b"host", b"testserver"), (b"content-type", b"application/json"),
               (b"content-length", str(len(body)).encode())]
    if coding != "identity":
        headers.append((b"content-encoding", coding.encode()))
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
             "method": "POST", "scheme": "http", "path": path, "raw_path": path.encode(),
             "root_path": "", "query_string": b"", "headers": headers,
             "client": ("127.0.0.1", 50000), "server": ("testserver", 80)}
    incoming = iter([{"type": "http.request", "body": body[:len(body) // 2],
                      "more_body": True}])
    sent: list[dict[str, Any]] = []

    async def receive() -> dict[str, Any]:
        return next(incoming, {"type": "http.disconnect"})

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    api.run(api.app(scope, receive, send))
    return sent


@pytest.mark.parametrize("coding", ["identity", "gzip"])
@pytest.mark.parametrize(("service", "path"), [("gateway", "/v1/windows"),
                                              ("perception", "/v1/perceive")])
def test_a_client_that_leaves_mid_upload_is_499_not_500(
        make_client: Make, walk: list[Window], caplog: pytest.LogCaptureFixture,
        service: str, path: str, coding: str) -> None:
    app = create_app(GatewaySettings()) if service == "gateway" else perception_app()
    api = make_client(app)
    raw = walk[0].model_dump_json().encode()
    body = gzip.compress(raw) if coding == "gzip" else raw
    with caplog.at_level(logging.DEBUG):
        sent = _cut_upload(api, path, body, coding)
    assert sent == []  # nobody to answer
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING or r.exc_info]
    assert any("closed the connection" in r.getMessage() and r.levelno == logging.INFO
               for r in caplog.records)
    text = api.get("/metrics").text
    assert (f'pgg_http_request_duration_seconds_count{{method="POST",route="{path}",'
            f'service="{service}",status="499"}} 1.0') in text  # the route, gzip or not
    assert 'status="500"' not in text and "internal-error" not in text


def test_a_gzip_window_is_timed_under_its_route(make_client: Make, walk: list[Window]) -> None:
    """Decoding the body (a copy of the ASGI scope) does not hide the route from the
    metrics: a gzip window is not timed as ``unmatched``."""
    api = make_client(create_app(GatewaySettings()))
    resp = api.post("/v1/windows", content=gzip.compress(walk[0].model_dump_json().encode()),
                    headers={"content-type": "application/json", "content-encoding": "gzip"})
    assert resp.status_code == 200, resp.text
    text = api.get("/metrics").text
    assert ('pgg_http_request_duration_seconds_count{method="POST",route="/v1/windows",'
            'service="gateway",status="200"} 1.0') in text
    assert 'route="unmatched"' not in text
