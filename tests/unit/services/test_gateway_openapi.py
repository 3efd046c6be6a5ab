"""The committed openapi.json is what the gateway serves (regenerate: see the module)."""

from __future__ import annotations

import json
from collections.abc import Callable

from fastapi import FastAPI
from svc_helpers import ROOT, AppClient

from services.gateway.app import create_app
from services.gateway.openapi import render
from services.gateway.settings import GatewaySettings

REGENERATE = "python -m services.gateway.openapi > openapi.json"


def test_committed_openapi_is_in_sync() -> None:
    committed = (ROOT / "openapi.json").read_text(encoding="utf-8")
    assert committed == render(), f"openapi.json is stale; regenerate with `{REGENERATE}`"


def test_served_openapi_is_3_1_with_problem_responses(
        make_client: Callable[[FastAPI], AppClient]) -> None:
    doc = make_client(create_app(GatewaySettings())).get("/openapi.json").json()
    assert doc["openapi"].startswith("3.1")
    assert doc == json.loads(render())
    post = doc["paths"]["/v1/windows"]["post"]
    assert set(post["responses"]) >= {"200", "409", "413", "422", "503"}
    assert "application/problem+json" in post["responses"]["422"]["content"]
    assert "Problem" in doc["components"]["schemas"]
    assert "HTTPValidationError" not in doc["components"]["schemas"]
