"""Bodies validated from bytes (services.common.body) behave as FastAPI's own bodies did."""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from PIL import Image
from svc_helpers import AppClient

from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.schemas import Window
from pgg.sim import ScenarioConfig, simulate
from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings
from services.grounding.app import create_app as grounding_app
from services.grounding.settings import GroundingSettings

Make = Callable[[FastAPI], AppClient]
JSON = {"content-type": "application/json"}


def _png(width: int, height: int) -> str:
    buf = io.BytesIO()
    Image.fromarray(np.zeros((height, width, 3), np.uint8)).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


@pytest.fixture(scope="module")
def sim_windows() -> list[Window]:
    return simulate(load_map(BUNDLED_MAP), ScenarioConfig(), seed=3, minutes=0.2).windows


def test_json_mode_equals_python_mode_on_simulated_windows(sim_windows: list[Window]) -> None:
    """What the routes now do (bytes -> model) equals what FastAPI did (loads -> model)."""
    for w in sim_windows:
        raw = w.model_dump_json().encode()
        assert Window.model_validate_json(raw) == Window.model_validate(json.loads(raw))


def test_images_decode_from_base64_in_json_mode(sim_windows: list[Window]) -> None:
    data = json.loads(sim_windows[0].model_dump_json())
    png = _png(4, 3)
    data["frames"][0]["images"] = {"left": {"data": png}}
    parsed = Window.model_validate_json(json.dumps(data))
    images = parsed.frames[0].images
    assert images is not None and images.left is not None
    assert images.left.data == base64.b64decode(png)
    assert parsed == Window.model_validate(data)


@pytest.fixture
def api(make_client: Make) -> AppClient:
    return make_client(create_app(GatewaySettings()))


def _problem(resp: Any, field: str) -> dict[str, Any]:
    assert resp.status_code == 422, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = resp.json()
    assert body["field"] == field, body
    return body


def test_truncated_json_names_body_and_where(api: AppClient,
                                             sim_windows: list[Window]) -> None:
    raw = sim_windows[0].model_dump_json().encode()[:100]
    body = _problem(api.post("/v1/windows", content=raw, headers=JSON), "body")
    assert "not valid JSON" in body["detail"] and "line 1 column" in body["detail"]


def test_missing_body_and_wrong_content_type_are_422_on_body(
        api: AppClient, sim_windows: list[Window]) -> None:
    _problem(api.post("/v1/windows", content=b"", headers=JSON), "body")
    raw = sim_windows[0].model_dump_json().encode()
    body = _problem(api.post("/v1/windows", content=raw,
                             headers={"content-type": "text/plain"}), "body")
    assert "application/json" in body["detail"] and "text/plain" in body["detail"]
    # a +json media type is JSON
    ok = api.post("/v1/windows", content=raw, headers={"content-type": "application/x+json"})
    assert ok.status_code == 200, ok.text


def test_nested_error_names_the_field_and_counts_the_rest(
        api: AppClient, sim_windows: list[Window]) -> None:
    data = json.loads(sim_windows[0].model_dump_json())
    data["frames"][2]["pose"]["lat_deg"] = 123.0
    data["frames"][4]["t_s"] = "soon"
    body = _problem(api.post("/v1/windows", json=data), "frames[2].pose.lat_deg")
    assert body["detail"].startswith("frames[2].pose.lat_deg: ")
    assert "(and 1 more)" in body["detail"]
    assert "123" not in body["detail"].split(":", 1)[0]


def test_top_level_not_an_object_is_422_on_body(api: AppClient) -> None:
    _problem(api.post("/v1/windows", content=b"[1, 2]", headers=JSON), "body")


def test_stage_service_body_errors_name_the_field(make_client: Make,
                                                  sim_windows: list[Window]) -> None:
    stage = make_client(grounding_app(GroundingSettings()))
    window = json.loads(sim_windows[0].model_dump_json())
    _problem(stage.post("/v1/ground", json={"model": "default", "window": window,
                                            "records": {"x": 5}}), "records.x")
    i = next(i for i, f in enumerate(window["frames"]) if f["detections"])
    window["frames"][i]["detections"][0]["score"] = 2.0
    _problem(stage.post("/v1/ground", json={"model": "default", "window": window,
                                            "records": {}}),
             f"window.frames[{i}].detections[0].score")


def test_openapi_documents_the_window_body(api: AppClient) -> None:
    doc = api.get("/openapi.json").json()
    body = doc["paths"]["/v1/windows"]["post"]["requestBody"]
    assert body["required"] is True
    assert body["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/Window"}
    schemas = doc["components"]["schemas"]
    for name in ("Window", "Frame", "Detection", "Pose", "CameraInfo", "EncodedImage"):
        assert name in schemas
    data = schemas["EncodedImage"]["properties"]["data"]
    assert data["type"] == "string" and data["contentEncoding"] == "base64"
